"""Fuzzing at volume (``python bench/bench_fuzz.py [--count N] [--seed S]``).

``--count`` (default 1,000,000) random and mutated frames (``tests/reliability/fuzzframes.py``:
valid frames of every DBC message, bit flips, other lengths, counters, CRCs and identifiers,
extended/remote/error frames, pure random frames) through the C codec's and the Python codec's
E2E receiver and through the host link's dispatch, each checked frame by frame against the
independent check there (cantools decode + a CRC-8/SAE-J1850 of its own + the profile-1
counter rule).  Prints the frames per second of each path (its own time), the accepted count
beside the independent check's, the rejections per reason, and the exceptions that escaped
and disagreements (target 0 each).  Exit 1 on any exception or disagreement.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "reliability"))  # the fuzzer and its oracle

from fuzzframes import REASONS, fuzz  # noqa: E402

from hdrive_hil.protocol import load_protocol  # noqa: E402
from hdrive_hil.protocol.codec import compiled_available  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=20000)
    args = ap.parse_args()
    protos = {"python": load_protocol(compiled=False)}
    if compiled_available():
        protos = {"c": load_protocol(compiled=True), **protos}
    w0 = time.monotonic()
    paths, fuzzer = fuzz(protos, args.count, args.seed, args.batch)
    wall = time.monotonic() - w0
    kinds = ", ".join(f"{k} {n}" for k, n in sorted(fuzzer.made.items()))
    print(f"fuzz: {args.count} frames, seed {args.seed}, {wall:.0f} s with the checks ({kinds})")
    bad = 0
    for path in paths:
        r = path.report
        c, p = r.counts, r.path_counts
        rejected = ", ".join(f"{k} {p[k]}" for k in REASONS[1:])
        print(f"fuzz {r.name}: {r.rate:,.0f} frames/s; accepted {p['accepted']} "
              f"(independent check: {c['accepted']}); "
              f"rejected {sum(p[k] for k in REASONS[1:])}: {rejected}")  # fmt: skip
        print(f"fuzz {r.name}: exceptions escaped {len(r.escaped)} (target 0), "
              f"disagreements with the independent check {len(r.disagreements)} "
              "(target 0)")  # fmt: skip
        for line in (r.escaped + r.disagreements)[:5]:
            print(f"  {line[:300]}")
        bad += len(r.escaped) + len(r.disagreements)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
