"""The stress mode of the mutation suite: many cases, every command in a subprocess.

    python -m tests.hardening.stress --cases 5000 --seed 1 --timeout 30 --jobs 2 \\
        --failures out/hardening

Prints the count of each outcome (``ok``/exit code, and every failure class) overall and by
mutation class, and writes each failing case to ``--failures``: the mutated file, the extra
files, ``case.txt`` (id, mutation, command, verdict) and the command's stdout and stderr.
Exit status 0 when no case failed, 1 otherwise. ``--only CLASS`` (repeatable) restricts the
mutation classes; ``--index N`` runs the one case ``SEED:N`` and prints its outcome.
"""

from __future__ import annotations

import argparse
import collections
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tests.hardening.driver import Outcome, run_subprocess
from tests.hardening.mutate import MUTATIONS, make_case


def run_one(seed: int, index: int, timeout: float, only: list[str] | None) -> list[Outcome]:
    """Generate and run case ``seed:index`` in a fresh sandbox."""
    mutation = None
    if only:
        mutation = only[index % len(only)]
    case = make_case(seed, index, mutation=mutation)
    with tempfile.TemporaryDirectory(prefix="blocksim-hardening-") as tmp:
        # Alternate the default (compiled when possible) and the plain path.
        return run_subprocess(case, Path(tmp), timeout=timeout, fast=None if index % 2 else False,
                              run_after_refusal=False)


def save_failure(folder: Path, outcome: Outcome) -> Path:
    """Write a failing outcome's files under ``folder``; the case's folder."""
    c = outcome.case
    d = folder / f"{c.seed}_{c.index:06d}_{c.mutation}_{outcome.command[0]}"
    d.mkdir(parents=True, exist_ok=True)
    (d / Path(c.target).name).write_bytes(c.text)
    for rel, data in c.extra_files[:20]:
        p = d / "extra" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    (d / "case.txt").write_text(
        f"{c.describe()}\ncommand: blocksim {' '.join(outcome.command)}\n"
        f"links: {list(c.links)}\nverdict: {outcome.verdict} ({outcome.reason})\n"
        f"exit: {outcome.code}\nseconds: {outcome.seconds:.2f}\n"
        f"regenerate: python -m tests.hardening.stress --seed {c.seed} --index {c.index}\n",
        encoding="utf-8")
    (d / "stdout.txt").write_text(outcome.stdout, encoding="utf-8")
    (d / "stderr.txt").write_text(outcome.stderr, encoding="utf-8")
    return d


def label(o: Outcome) -> str:
    """``ok (exit N)`` or the failure class."""
    return f"ok (exit {o.code})" if o.ok else o.verdict


def main(argv: list[str] | None = None) -> int:
    """Run the stress mode; 0 when no case failed."""
    p = argparse.ArgumentParser(prog="python -m tests.hardening.stress",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=5000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--start", type=int, default=0, help="first case index")
    p.add_argument("--index", type=int, help="run only this case index and print it")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds per command")
    p.add_argument("--jobs", type=int, default=2, help="cases run at the same time")
    p.add_argument("--failures", default="out/hardening", help="folder for failing cases")
    p.add_argument("--only", action="append", choices=sorted(MUTATIONS),
                   help="only this mutation class (repeatable)")
    args = p.parse_args(argv)
    if args.index is not None:
        outcomes = run_one(args.seed, args.index, args.timeout, args.only)
        for o in outcomes:
            print(o.report() if not o.ok else f"{o.case.describe()[:200]}\n  "
                  f"blocksim {o.command[0]}: {label(o)} in {o.seconds:.1f} s\n  "
                  f"{(o.stderr.strip().splitlines() or [''])[-1][:300]}")
        return 0 if all(o.ok for o in outcomes) else 1

    folder = Path(args.failures)
    if folder.exists():
        shutil.rmtree(folder)
    totals: collections.Counter[str] = collections.Counter()
    by_class: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    failed_cases = 0
    t0 = time.perf_counter()
    indices = range(args.start, args.start + args.cases)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = pool.map(lambda i: run_one(args.seed, i, args.timeout, args.only), indices)
        for n, outcomes in enumerate(results, 1):
            bad = [o for o in outcomes if not o.ok]
            for o in outcomes:
                totals[label(o)] += 1
                by_class[o.case.mutation][label(o)] += 1
            if bad:
                failed_cases += 1
                for o in bad:
                    save_failure(folder, o)
                    print(f"FAIL {o.verdict}: {o.case.describe()[:160]} "
                          f"({o.command[0]}: {o.reason[:120]})", flush=True)
            if n % 100 == 0:
                print(f"... {n} cases, {failed_cases} failing, "
                      f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    print(f"\n{args.cases} cases (seed {args.seed}), {sum(totals.values())} commands, "
          f"{time.perf_counter() - t0:.0f} s; {failed_cases} cases failed")
    for k, v in sorted(totals.items()):
        print(f"  {k:<14} {v}")
    print("\nby mutation class:")
    for name in sorted(by_class):
        counts = ", ".join(f"{k} {v}" for k, v in sorted(by_class[name].items()))
        print(f"  {name:<16} {counts}")
    if failed_cases:
        print(f"\nfailing cases written to {folder}")
    return 0 if failed_cases == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
