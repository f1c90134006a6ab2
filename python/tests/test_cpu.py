"""The CPU check before the native module loads: a CPU without the x86-64-v3 baseline gets an
ImportError naming what it lacks, not a SIGILL."""

import platform
import sys

import pytest

from coopmerge import _cpu, build_info

V3 = set(_cpu.X86_64_V3) | {"sse2", "sse4_2", "popcnt"}


def test_a_v3_cpu_passes_and_an_older_one_is_told_what_it_lacks(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(_cpu, "required_flags", lambda: _cpu.X86_64_V3)
    monkeypatch.setattr(_cpu, "_cpu_flags", lambda: V3)
    _cpu.check_cpu()
    monkeypatch.setattr(_cpu, "_cpu_flags", lambda: V3 - {"avx2", "fma"})
    with pytest.raises(ImportError, match=r"compiled for a CPU with avx2, fma, which this CPU lacks.*target-cpu=native"):
        _cpu.check_cpu()
    # a module built for an SSE2-only target loads on that CPU
    monkeypatch.setattr(_cpu, "required_flags", lambda: ())
    _cpu.check_cpu()


def test_the_recorded_target_is_the_modules_own():
    # python/build.rs records what the module was compiled for; the module says the same
    from coopmerge._target import TARGET_FEATURES

    for name, enabled in build_info():
        assert (name in TARGET_FEATURES) == enabled, name
    required = _cpu.required_flags()
    assert set(_cpu.X86_64_V3) <= set(required) or not dict(build_info())["avx2"]
