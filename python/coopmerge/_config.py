"""Configs from Python: a scenario given as a dict or a TOML path, and run configs as the
CLI's `--set KEY=VALUE` overrides (dotted keys, TOML literals)."""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Mapping
from typing import Any


def scenario_json(config: Mapping[str, Any] | str | os.PathLike | None) -> str | None:
    """A scenario config (dict of the scenario's keys, or a TOML file of them) as the JSON the
    native module reads; unknown keys are refused there, by name."""
    if config is None:
        return None
    if isinstance(config, (str, os.PathLike)):
        path = os.fspath(config)
        with open(path, "rb") as f:
            try:
                table = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"invalid scenario config {path}: {e}") from None
        return json.dumps(table)
    if not isinstance(config, Mapping):
        raise TypeError(
            f"config must be a dict or a path to a TOML file, not {type(config).__name__}"
        )
    return json.dumps(dict(config))


def toml_literal(value: Any, key: str) -> str:
    """`value` as a TOML literal, as `--set key=value` takes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v, key) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_literal(v, key)}" for k, v in value.items()) + "}"
    raise TypeError(f"config key {key}: cannot write a {type(value).__name__} as a TOML value")


def overrides(values: Mapping[str, Any] | None, prefix: str = "") -> list[str]:
    """A nested dict of config values as `KEY=VALUE` overrides: {"train": {"steps": 10}} gives
    ["train.steps=10"]. A dotted key is kept as it is ({"train.steps": 10} is the same)."""
    out: list[str] = []
    for k, v in (values or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out += overrides(v, key + ".")
        else:
            out.append(f"{key}={toml_literal(v, key)}")
    return out
