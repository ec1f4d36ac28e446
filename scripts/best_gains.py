#!/usr/bin/env python
"""The best sample of a gain study (the procedure of studies/*_gains.toml, docs/controllers.md):
among the samples that end ok with no end-stop contact, those whose objective is within
``--within`` (2 %) of the smallest; of those, the one with the least ``--tiebreak`` (the
valve command travel: the quietest of the equally good).

    python scripts/best_gains.py runs/sweeps/pid_gains
    python scripts/best_gains.py runs/sweeps/adaptive_gain --mean-over friction_factor
    python scripts/best_gains.py runs/sweeps/pid_gains \
        --objective joints.shoulder.phases.rest.rms_error

``--mean-over P``: the objective is the mean over the values of parameter P (every one of
them must end ok), per combination of the other parameters. Prints the best ``--top``
candidates, best first.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict

from hydrocascade.studies import read_results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a sweep directory or its results table")
    ap.add_argument("--objective", help="column to minimise (default: the first joint's "
                    "rms_error over the run)")
    ap.add_argument("--mean-over", metavar="PARAMETER", help="average the objective over "
                    "this parameter's values")
    ap.add_argument("--within", type=float, default=0.02, help="candidates within this "
                    "fraction of the best objective are equally good (default 0.02)")
    ap.add_argument("--tiebreak", default="activity.command_travel", help="the column that "
                    "decides among the equally good (smallest; default the valve command "
                    "travel, V/s)")
    ap.add_argument("--top", type=int, default=5)
    args = ap.parse_args(argv)
    cols, meta = read_results(args.results)
    params = list(meta.get("columns", []))
    n = len(cols["sample"])
    objective = args.objective or next(c for c in cols if c.startswith("joints.")
                                       and c.endswith(".rms_error") and c.count(".") == 2)
    contacts = cols.get("events.end_stop_contacts", [0] * n)
    groups: dict[tuple, list] = defaultdict(list)
    ties: dict[tuple, list] = defaultdict(list)
    keys = [p for p in params if p != args.mean_over]
    tb = cols.get(args.tiebreak, [0.0] * n)
    for i in range(n):
        ok = cols["status"][i] == "ok" and not contacts[i]
        v = cols[objective][i]
        ok = ok and isinstance(v, (int, float)) and math.isfinite(v)
        groups[tuple(cols[p][i] for p in keys)].append(v if ok else None)
        ties[tuple(cols[p][i] for p in keys)].append(tb[i] if tb[i] is not None else math.inf)
    scored = []
    for k, vals in groups.items():
        if any(v is None for v in vals):
            continue
        scored.append((sum(vals) / len(vals), k, len(vals), sum(ties[k]) / len(ties[k])))
    if not scored:
        print("no sample (group) ended ok without end-stop contact", file=sys.stderr)
        return 1
    scored.sort(key=lambda x: x[0])
    what = f"mean over {args.mean_over} of " if args.mean_over else ""
    print(f"objective: {what}{objective} (smallest first; {len(scored)} of {len(groups)} "
          "candidates ended ok without end-stop contact)")

    def shown(k):
        return ", ".join(f"{p} = {v:g}" if isinstance(v, float) else f"{p} = {v}"
                         for p, v in zip(keys, k, strict=True))

    for value, k, m, tie in scored[:args.top]:
        print(f"  {value:.6g}  {shown(k)}  ({args.tiebreak} {tie:.4g})" +
              (f"  ({m} samples)" if args.mean_over else ""))
    best = scored[0][0]
    equal = [s for s in scored if s[0] <= best * (1.0 + args.within)]
    choice = min(equal, key=lambda x: x[3])
    print(f"chosen ({len(equal)} within {100 * args.within:g} % of the best, the least "
          f"{args.tiebreak}): {shown(choice[1])}, objective {choice[0]:.6g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
