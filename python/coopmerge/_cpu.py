"""The CPU check that runs before the native module loads.

The extension module is compiled for a target CPU: the project's baseline is x86-64-v3 (AVX2,
FMA, BMI1/2, F16C, LZCNT, MOVBE: Intel Haswell, AMD Excavator and every later x86-64 core;
`.cargo/config.toml`), and a build for another machine records its own features. Loading a
module on a CPU without one of them dies of SIGILL at the first such instruction, with no
message; this check turns that into an ImportError that says what is missing and how to build
for the machine instead. `coopmerge/_target.py`, written by python/build.rs at build time,
says what the module needs; without it the baseline is assumed.
"""

from __future__ import annotations

import platform
import sys

# /proc/cpuinfo's names of the x86-64-v3 features beyond the v1/v2 ones (lzcnt is "abm").
X86_64_V3 = ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe")
# Rust's names of the x86-64 features worth checking, and /proc/cpuinfo's for them.
RUST_TO_CPUINFO = {
    "sse3": "pni", "ssse3": "ssse3", "sse4.1": "sse4_1", "sse4.2": "sse4_2", "popcnt": "popcnt",
    "avx": "avx", "avx2": "avx2", "fma": "fma", "bmi1": "bmi1", "bmi2": "bmi2", "f16c": "f16c",
    "lzcnt": "abm", "movbe": "movbe", "avx512f": "avx512f", "avx512bw": "avx512bw",
    "avx512cd": "avx512cd", "avx512dq": "avx512dq", "avx512vl": "avx512vl",
}


def required_flags() -> tuple[str, ...]:
    """The /proc/cpuinfo flags the compiled module needs."""
    try:
        from coopmerge._target import ARCH, TARGET_FEATURES
    except ImportError:
        return X86_64_V3
    if ARCH != "x86_64":
        return ()
    return tuple(sorted({RUST_TO_CPUINFO[f] for f in TARGET_FEATURES if f in RUST_TO_CPUINFO}))


def missing_features(flags: set[str], required: tuple[str, ...] = X86_64_V3) -> list[str]:
    """The required features absent from a CPU's flag set."""
    return [f for f in required if f not in flags]


def _cpu_flags() -> set[str] | None:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        return None
    return None


def check_cpu() -> None:
    """Raise ImportError on an x86-64 Linux CPU without the features the module needs."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        return
    flags = _cpu_flags()
    if flags is None:
        return
    missing = missing_features(flags, required_flags())
    if missing:
        raise ImportError(
            "coopmerge's native module was compiled for a CPU with "
            + ", ".join(missing)
            + ", which this CPU lacks. Build it for this machine instead: "
            "RUSTFLAGS='-C target-cpu=native' pip install ./python "
            "(results are the same bits on every instruction set; docs/python.md)"
        )
