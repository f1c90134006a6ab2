"""What `coopmerge.sweep` and `coopmerge.search` share: joining (or starting) a Ray cluster for
the length of a call, and writing their driver-side files atomically."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any


def import_ray():
    """Ray, or an ImportError that says how to install it."""
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "coopmerge.sweep and coopmerge.search need Ray: pip install 'coopmerge[ray]' "
            "(ray[tune] and optuna)"
        ) from e
    return ray


@contextlib.contextmanager
def ray_session(
    address: str | None,
    num_cpus: int | None = None,
    runtime_env: Mapping[str, Any] | None = None,
    verbose: bool = False,
) -> Iterator[Any]:
    """Ray, initialised for the body: the cluster this process already joined, else the one at
    `address`, else a new local instance of `num_cpus` CPUs. Only a session started here is shut
    down at the end."""
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    kwargs: dict[str, Any] = {"address": address, "log_to_driver": verbose}
    if runtime_env:
        kwargs["runtime_env"] = dict(runtime_env)
    if address is None:
        # options of a new local instance; Ray refuses them when joining a running cluster
        kwargs.update(num_cpus=num_cpus, include_dashboard=False)
    ray.init(**{k: v for k, v in kwargs.items() if v is not None})
    try:
        yield ray
    finally:
        ray.shutdown()


def write_atomic(path: Path, text: str) -> None:
    """`text` into `path` through a hidden sibling and one rename: a reader sees the old file
    or the new one, never a part."""
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
