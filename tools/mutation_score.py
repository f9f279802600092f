#!/usr/bin/env python3
"""Score a mutmut run of the safety layer (``make mutation``) against its list of
equivalent mutants.

Reads ``mutmut results --all true`` (run in the repository, after ``mutmut run``) and the
table of equivalent mutants in ``docs/mutation.md`` (rows ``| `name` | why |``). A mutant
that timed out or whose test process died counts as killed (the tests noticed: they did
not finish); a mutant no test reached counts as surviving. The score is killed / (all -
equivalent); exit 1 below ``--target`` (0.95), or when a listed name is no mutant of the
run (the list is stale: mutmut renumbered it). Survivors listed nowhere, and listed
mutants a test killed (to be re-read: see ``recheck`` below), are printed.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The tests noticed: they failed, did not finish, or their process died (a mutated loop
#: that never ends, growing a list until the worker is killed).
KILLED = {"killed", "timeout", "segfault"}
SURVIVED = {"survived", "no tests"}


def results(mutmut: str) -> dict[str, str]:
    """Mutant name -> status, from ``mutmut results --all true``."""
    out = subprocess.run(
        [mutmut, "results", "--all", "true"],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    ).stdout
    found = {}
    for line in out.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and name:
            found[name] = status.strip()
    return found


def equivalent(doc: Path) -> dict[str, str]:
    """Mutant name -> why it is equivalent, from the doc's table."""
    rows = re.findall(r"^\|\s*`([^`]+)`\s*\|\s*(.+?)\s*\|\s*$", doc.read_text(), re.M)
    return dict(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--doc", type=Path, default=REPO / "docs" / "mutation.md")
    p.add_argument("--target", type=float, default=0.95)
    p.add_argument("--mutmut", default=str(Path(sys.executable).with_name("mutmut")))
    args = p.parse_args(argv)
    status = results(args.mutmut)
    if not status:
        print("no mutmut results: run `mutmut run` first", file=sys.stderr)
        return 1
    listed = equivalent(args.doc)
    counts = Counter(status.values())
    unchecked = sorted(n for n, s in status.items() if s not in KILLED | SURVIVED)
    survivors = sorted(n for n, s in status.items() if s in SURVIVED)
    unexplained = [n for n in survivors if n not in listed]
    # a listed name that is no mutant of this run: the list is stale (renumbered); fails.
    # A listed mutant that was killed is reported for re-reading but does not fail: each
    # full run on this loaded 2-CPU machine kills three or four of the listed mutants, a
    # different few each time, through the load-sensitive tests of the selection (the
    # same mutants survive the next run); a listed mutant that timed out stays listed.
    stale = sorted(n for n in listed if n not in status or status[n] not in KILLED | SURVIVED)
    recheck = sorted(n for n in listed if status.get(n) in KILLED - {"timeout"})
    equivalents = [n for n in status if n in listed]
    non_equivalent = len(status) - len(equivalents)
    killed = sum(1 for n, s in status.items() if s in KILLED and n not in listed)
    score = killed / non_equivalent if non_equivalent else 1.0
    print(f"mutants: {len(status)} ({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))})")
    print(f"equivalent (listed in {args.doc.name}): {len(equivalents)}")
    for name in equivalents:
        if status[name] != "survived":
            print(f"  listed as equivalent, {status[name]} in this run: {name}")
    print(f"killed {killed} of {non_equivalent} non-equivalent: {score:.1%}")
    for name in unexplained:
        print(f"  survived, not listed as equivalent: {name}")
    for name in unchecked:
        print(f"  not checked ({status[name]}): {name}")
    for name in stale:
        print(f"  listed as equivalent but {status.get(name, 'not a mutant')}: {name}")
    for name in recheck:
        print(f"  listed as equivalent but killed (re-read it: `mutmut show {name}`): {name}")
    ok = score >= args.target and not stale and not unchecked
    if ok:
        print("target met")
    else:
        why = [f"score below {args.target:.0%}"] if score < args.target else []
        why += ["stale entries in the list"] if stale else []
        why += ["mutants not checked"] if unchecked else []
        print(f"target {args.target:.0%} not met: {', '.join(why)}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
