"""Timing helper shared by the benchmark scripts (run them as ``python benchmarks/bench_*.py``)."""

import time

import numpy as np


def best_of(fn, repeat=5, number=2000):
    """Best per-call wall time (s) of ``fn()`` over ``repeat`` runs of ``number`` calls."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t) / number)
    return best
