"""``make mutants``: run each deliberate breakage of the core (tests/mutants/mutants.py) against
its family's tests and show which tests caught it.

    python tools/mutants.py [NAME ...] [--all] [--control] [--list]

A mutant is caught when its tests fail (pytest stops at the first failure, ``-x``, unless
``--all`` asks for every test that catches it); one that
passes them is a hole in the tests and makes the exit status 1. ``--control`` first runs each
selection without the mutant (it must pass, or the catch means nothing). Not part of
``make test``: each mutant reruns part of a family's tests.
"""

import argparse
import os
import pathlib
import re
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.mutants.mutants import MUTANTS  # noqa: E402


def _pytest(tests, mutant=None, first=True):
    env = dict(os.environ)
    env.pop("SCANLAB_MUTANT", None)
    if mutant is not None:
        env["SCANLAB_MUTANT"] = mutant
    cmd = [sys.executable, "-m", "pytest", "-q", *(["-x"] if first else []), "-rf",
           "--no-header", "-p",
           "no:cacheprovider", "-p", "tests.mutants.plugin", *tests]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    failed = re.findall(r"^FAILED (\S+)", proc.stdout, re.M)
    return proc.returncode, failed, time.perf_counter() - t0, proc.stdout + proc.stderr


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutants to run (default: all)")
    ap.add_argument("--all", action="store_true",
                    help="run every selected test under each mutant, not only to the first "
                    "failure")
    ap.add_argument("--control", action="store_true",
                    help="run each selection unmutated first (it must pass)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    unknown = set(args.names) - {m.name for m in MUTANTS}
    if unknown:
        print(f"unknown mutant(s) {', '.join(sorted(unknown))}")
        return 2
    if args.list:
        for m in chosen:
            print(f"{m.name:30s} {m.module:30s} {m.what}")
        return 0
    rows, holes = [], 0
    for m in chosen:
        if args.control:
            code, failed, _, out = _pytest(m.tests)
            if code != 0:
                print(f"{m.name}: its tests fail without the mutant ({', '.join(failed)}):\n"
                      f"{out[-2000:]}")
                return 2
        code, failed, dt, out = _pytest(m.tests, m.name, first=not args.all)
        if code == 1 and failed:
            verdict = "caught"
        elif code == 0:
            verdict, holes = "NOT CAUGHT", holes + 1
        else:
            verdict, holes = f"error (pytest exit {code})", holes + 1
            print(out[-3000:])
        rows.append((m.name, m.what, " ".join(m.tests), verdict, ", ".join(failed), dt))
        print(f"{m.name}: {verdict} {', '.join(failed)} ({dt:.0f} s)", flush=True)
    head = "tests that caught it" if args.all else "first test that caught it"
    print(f"\n| mutant | breakage | tests run | verdict | {head} |")
    print("|---|---|---|---|---|")
    for name, what, tests, verdict, failed, _ in rows:
        print(f"| `{name}` | {what} | `{tests}` | {verdict} | `{failed}` |" if failed else
              f"| `{name}` | {what} | `{tests}` | {verdict} | |")
    return 1 if holes else 0


if __name__ == "__main__":
    sys.exit(main())
