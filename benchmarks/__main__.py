"""Run benchmarks: `python -m benchmarks [AREA ...] [-- OPTIONS]`.

Each `benchmarks/bench_<area>.py` has a `main()` that measures, prints and writes its results
file under `benchmarks/results/`. Options after the area names (from the first one starting
with "-") are passed to each chosen benchmark as its command line.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import benchmarks


def main(argv: list[str]) -> int:
    split = next((i for i, arg in enumerate(argv) if arg.startswith("-")), len(argv))
    argv, options = argv[:split], [arg for arg in argv[split:] if arg != "--"]
    names = sorted(
        info.name
        for info in pkgutil.iter_modules(benchmarks.__path__)
        if info.name.startswith("bench_")
    )
    wanted = [f"bench_{area}" for area in argv] or names
    unknown = sorted(set(wanted) - set(names))
    if unknown:
        print(
            f"unknown benchmark(s): {', '.join(unknown)}; have: {', '.join(names)}", file=sys.stderr
        )
        return 2
    status = 0
    for name in wanted:
        print(f"== {name}", flush=True)
        sys.argv = [f"benchmarks/{name}.py", *options]  # the benchmark reads its own options
        status |= int(importlib.import_module(f"benchmarks.{name}").main() or 0)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
