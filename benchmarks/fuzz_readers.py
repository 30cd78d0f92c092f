"""Fuzzing every reader with many mutated valid files (the harness of tests/io/fuzz_inputs.py).

Run: ``PYTHONPATH=src /work/venv/bin/python benchmarks/fuzz_readers.py [--examples 300] [--seed 1]
[--only bag,yaml]`` (``--quick``: 40 per reader). Each reader gets ``--examples`` seeded random
lists of 1-3 mutations (byte flips, truncation, duplicated or removed lines, a number replaced by a
huge, NaN, infinite or non-numeric token, a byte order mark, an invalid UTF-8 byte, swapped fields)
of a valid file. Prints a table (reader, examples, valid results, errors naming the file, bad
messages, crashes) and the first failures of each reader, and writes
benchmarks/results/fuzz_readers.json. A failure is an exception other than a TagvioError, a
TagvioError whose message does not name the file, a numpy warning (printed), or a "valid" result
that is not (times not increasing, non-finite values). Trajectory readers (area ``trajectory``)
are another area's: reported here, fixed there.
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "io"))

from fuzz_inputs import TARGETS, Prepared, random_mutations

OUT = Path(__file__).resolve().parent / "results" / "fuzz_readers.json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--examples", type=int, default=300, help="mutated inputs per reader")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", default="", help="comma-separated parts of reader names")
    ap.add_argument("--quick", action="store_true", help="40 examples per reader")
    args = ap.parse_args()
    n = 40 if args.quick else args.examples
    only = [s for s in args.only.split(",") if s]
    base = Path(tempfile.mkdtemp(prefix="fuzz-bench-"))
    rows: list[dict[str, Any]] = []
    print(f"{'reader':<28} {'area':<10} {'examples':>8} {'valid':>6} {'errors':>6} {'bad msg':>7} "
          f"{'crashes':>7} {'s':>6}")
    for target in TARGETS:
        if only and not any(o in target.name for o in only):
            continue
        prepared = Prepared(target, base)
        rng = random.Random(f"{args.seed}:{target.name}")
        counts = {"valid": 0, "error": 0, "bad_message": 0, "crash": 0}
        failures: list[dict[str, Any]] = []
        t0 = time.perf_counter()
        for _ in range(n):
            muts = random_mutations(rng)
            v = prepared.run(muts)
            counts[v.outcome] += 1
            if not v.ok and len(failures) < 10:
                failures.append({"outcome": v.outcome, "detail": v.detail,
                                 "mutations": [m.__dict__ for m in muts]})
        dt = time.perf_counter() - t0
        rows.append({"reader": target.name, "area": target.area, "examples": n, **counts,
                     "seconds": round(dt, 2), "failures": failures})
        print(f"{target.name:<28} {target.area:<10} {n:>8} {counts['valid']:>6} {counts['error']:>6} "
              f"{counts['bad_message']:>7} {counts['crash']:>7} {dt:>6.1f}", flush=True)
    for r in rows:
        for f in r["failures"][:3]:
            print(f"  {r['reader']}: {f['outcome']}: {f['detail'][:200]}")
    total = sum(r["bad_message"] + r["crash"] for r in rows)
    print(f"{sum(r['examples'] for r in rows)} examples, {total} failures")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"seed": args.seed, "examples_per_reader": n,
                               "python": platform.python_version(), "machine": platform.machine(),
                               "readers": rows}, indent=1) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
