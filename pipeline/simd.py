"""What machine the kernels are compiled for, and the same kernels compiled for another SIMD width (issue 18).

`drumflow bench` prints the CPU model, numba's target and the vector extensions first: its figures are of
this machine and never compare with another's. On an AVX-512 machine it also times the kernels compiled
for AVX2 alone (NUMBA_CPU_NAME=haswell with AVX-512 switched off, in a process of its own with a cache of
its own), so that no change is tuned to one width only; docs/benchmarks.md keeps what both showed.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

# Haswell's extensions (the AVX2 + FMA machines: Intel since 2013, AMD Zen 1-3), AVX-512 explicitly off: a
# CPU name alone keeps the host's features, so on an AVX-512 host it would still emit AVX-512.
AVX2_FEATURES = ",".join(["+64bit", "+avx", "+avx2", "+bmi", "+bmi2", "+cmov", "+cx16", "+cx8", "+f16c", "+fma",
                          "+fsgsbase", "+fxsr", "+lzcnt", "+mmx", "+movbe", "+pclmul", "+popcnt", "+rdrnd", "+sahf",
                          "+sse", "+sse2", "+sse3", "+sse4.1", "+sse4.2", "+ssse3", "+xsave", "+xsaveopt",
                          "-avx512f", "-avx512bw", "-avx512cd", "-avx512dq", "-avx512vl"])


def machine() -> dict:
    """The CPU model (from /proc/cpuinfo), numba's target CPU and its vector extensions."""
    import llvmlite.binding as llvm
    from numba.core import config

    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    target = config.CPU_NAME or llvm.get_host_cpu_name()
    features = config.CPU_FEATURES or llvm.get_host_cpu_features().flatten()
    on = [f[1:] for f in features.split(",") if f.startswith("+")]
    simd = [f for f in ("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512vl", "neon", "sve") if f in on]
    return {"cpu": model, "target": target, "simd": simd, "cores": os.cpu_count()}


def describe(m: dict) -> str:
    return f"{m['cpu']}, {m['cores']} cores; numba target {m['target']}, SIMD {' '.join(m['simd']) or 'none'}"


KERNELS = """
import json
from pipeline import bench
out = {}
for omega in (0.8, 0.1):
    t = bench.kernels_side_by_side(omega, 0.05)
    out[str(omega)] = t
print(json.dumps(out))
"""


def kernels_at_avx2() -> dict | None:
    """bench.kernels_side_by_side in continuous flow (0.8) and stick-slip (0.1), compiled for AVX2 in a process
    of its own; None on a machine without AVX-512 (its own kernels are AVX2 or narrower already)."""
    if "avx512f" not in machine()["simd"]:
        return None
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CPU_NAME": "haswell", "NUMBA_CPU_FEATURES": AVX2_FEATURES,
               "NUMBA_CACHE_DIR": cache}
        p = subprocess.run([sys.executable, "-c", KERNELS], env=env, capture_output=True, text=True, check=True)
    return {float(k): v for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items()}
