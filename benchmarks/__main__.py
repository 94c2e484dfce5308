"""Run every benchmark module in this package and print a table of medians.

Each module ``bench_*.py`` defines ``run() -> list[Result]``; results are printed as they come,
so everything compared in one table was measured in the same process, one after the other.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time

import benchmarks
from benchmarks.common import Result, print_results


def main() -> int:
    mods = sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__)
                  if m.name.startswith("bench_"))
    only = sys.argv[1:]
    results: list[Result] = []
    t0 = time.perf_counter()
    ran = 0
    for name in mods:
        if only and not any(o in name for o in only):
            continue
        ran += 1
        mod = importlib.import_module(f"benchmarks.{name}")
        sys.stdout.write(f"\n== {name} ==\n")
        sys.stdout.flush()
        res = mod.run()
        print_results(res)
        results.extend(res)
    if not mods:
        sys.stdout.write("no benchmarks defined yet\n")
    sys.stdout.write(f"\n{len(results)} benchmark rows from {len(mods)} module(s) in "
                     f"{time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
