"""Run every ``bench/bench_*.py`` (or those named on the command line): ``python -m bench [NAME ...]``."""

import importlib
import pathlib
import sys
import time


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    here = pathlib.Path(__file__).parent
    names = sorted(p.stem for p in here.glob("bench_*.py"))
    if argv:
        unknown = [a for a in argv if f"bench_{a}" not in names and a not in names]
        if unknown:
            print(f"unknown benchmark(s) {', '.join(unknown)}; have {', '.join(names)}")
            return 2
        names = [n for n in names if n in argv or n[len("bench_"):] in argv]
    for name in names:
        print(f"\n=== {name} ===", flush=True)
        t0 = time.perf_counter()
        importlib.import_module(f"bench.{name}").main()
        print(f"({name}: {time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
