"""Run every benchmark module (bench/bench_*.py) in turn, or the ones named on the command line.

A name runs the module of that name (`render`: bench_render), or else every module whose name holds it
(`calibrate_`: the bench_calibrate_* ones). A benchmark that fails is reported and the others still
run; the exit code says whether all ran.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time
import traceback

import bench


def select(modules: list[str], names: list[str]) -> list[str]:
    """The modules the names ask for, in the modules' order: all when no name is given."""
    if not names:
        return modules
    chosen: set[str] = set()
    for name in names:
        exact = {name, f"bench_{name}"} & set(modules)
        chosen |= exact or {m for m in modules if name in m}
    return [m for m in modules if m in chosen]


def main(names: list[str]) -> int:
    modules = select(sorted(m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_")), names)
    if not modules:
        print(f"no benchmark module matches {' '.join(names)}", file=sys.stderr)
        return 2
    failed = []
    for name in modules:
        print(f"== {name}", flush=True)
        started = time.perf_counter()
        try:
            importlib.import_module(f"bench.{name}").main()
        except Exception:
            traceback.print_exc()
            failed.append(name)
        print(f"   ({time.perf_counter() - started:.1f} s)\n", flush=True)
    if failed:
        print(f"benchmarks that failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
