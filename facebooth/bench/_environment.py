"""What every benchmark fixes and reports: BLAS threads, numba threads, the machine.

Benchmarks measure speed as a ratio against a baseline measured in the same run. BLAS
thread pools decide such baselines on a loaded two-core machine (an idle OpenBLAS
thread spinning costs a 4x3 product tens of milliseconds), so every benchmark runs its
timed code inside :func:`benchmark_environment`, which limits BLAS to one thread, and
puts :func:`describe_environment` into its JSON.
"""

from __future__ import annotations

import contextlib
import os
import platform
import time
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def benchmark_environment(blas_threads: int = 1):
    """Limit BLAS (and OpenMP) thread pools to ``blas_threads`` for the block."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=blas_threads):
        yield


def describe_environment(blas_threads: int = 1) -> dict:
    """The settings a benchmark's figures depend on, for its JSON output."""
    from threadpoolctl import threadpool_info

    pools = [
        {"api": p.get("internal_api"), "threads": p.get("num_threads"), "version": p.get("version")}
        for p in threadpool_info()
    ]
    try:
        import numba

        numba_version = numba.__version__
    except ImportError:
        numba_version = None
    return {
        "blas_threads": blas_threads,
        "thread_pools": pools,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "numba": numba_version,
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "cpu": describe_cpu(),
    }


# The vector extensions kernels dispatch on (LLVM's names, x86 and ARM).
_VECTOR_FEATURES = (
    "sse4.2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512vnni", "neon", "sve",
)  # fmt: skip


def describe_cpu() -> dict:
    """The processor: its model name, LLVM's name for it (what numba compiles for) and
    which of the vector extensions kernels dispatch on it has."""
    from llvmlite import binding  # numba's compiler: its view of the CPU is the kernels'

    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):  # Linux names the model; other systems may not
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    features = binding.get_host_cpu_features()
    return {
        "model": model,
        "llvm_name": binding.get_host_cpu_name(),
        "vector_extensions": [f for f in _VECTOR_FEATURES if features.get(f)],
    }


def median_time(func, *, repeats: int = 5, warmup: int = 1):
    """Run ``func()`` ``warmup`` + ``repeats`` times; return (median seconds, last result)."""
    result = None
    for _ in range(warmup):
        result = func()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = func()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def interleaved_times(funcs: dict, *, repeats: int = 5, warmup: int = 1):
    """Time several functions in turns: the median seconds of each and its last result.

    Each round calls every function once, the order rotated from round to round, so
    that a change of the machine's load during the run (shared machines) falls on all
    of them alike instead of on whichever was timed in that stretch; ratios between
    them are then steadier than from timing each in a block of its own.

    Parameters
    ----------
    funcs : dict of str to callable
    repeats, warmup : int
        Timed rounds, and untimed rounds before them.

    Returns
    -------
    times : dict of str to float
    results : dict of str to object
    """
    names = list(funcs)
    results = {}
    for _ in range(warmup):
        for name in names:
            results[name] = funcs[name]()
    times = {name: [] for name in names}
    for r in range(repeats):
        k = r % len(names)
        for name in names[k:] + names[:k]:
            t0 = time.perf_counter()
            results[name] = funcs[name]()
            times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t)) for name, t in times.items()}, results
