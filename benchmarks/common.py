"""Small timing helpers: repeat a callable, report median and p99 in one table."""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from typing import Callable


@dataclass
class Result:
    """One benchmark row: a name, its median and p99 in seconds, repetitions, and a remark."""

    name: str
    median_s: float
    p99_s: float
    n: int
    remark: str = ""
    unit: str = "s"  # rows that report a value instead of a time set their unit here


def measure(name: str, fn: Callable[[], object], *, n: int = 50, warmup: int = 3,
            remark: str = "") -> Result:
    """Time ``fn()`` ``n`` times after ``warmup`` calls; median and 99th percentile."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    p99 = times[min(len(times) - 1, int(round(0.99 * (len(times) - 1))))]
    return Result(name, statistics.median(times), p99, n, remark)


def _fmt(s: float) -> str:
    if s < 1e-3:
        return f"{s * 1e6:9.1f} us"
    if s < 1.0:
        return f"{s * 1e3:9.2f} ms"
    return f"{s:9.2f} s "


def print_results(results: list[Result]) -> None:
    """Print rows: name, median, p99, n, remark."""
    for r in results:
        if r.unit != "s":
            sys.stdout.write(f"{r.name:48s} value  {r.median_s:11.3g} {r.unit:<4s}{'':18s}"
                             f"n={r.n:<5d} {r.remark}\n")
            continue
        sys.stdout.write(f"{r.name:48s} median {_fmt(r.median_s)}  p99 {_fmt(r.p99_s)}  "
                         f"n={r.n:<5d} {r.remark}\n")
    sys.stdout.flush()
