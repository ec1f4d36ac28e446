#!/usr/bin/env python3
"""A headless run through the library: configure, simulate, write the run directory.

    python scripts/simulate.py --out /tmp/run1 --duration 6
    python scripts/simulate.py my.toml --set controller.gains.K_D=250 --no-compensation

What ``hydrocascade simulate`` does, in a dozen lines: ``load_config`` (the
paper's experiment on the benchmark rig, updated by a TOML file and ``--set``
overrides), ``run_to_directory`` (config.toml, run.mcap, run.rrd, summary.json),
and the metrics the run computed as it went (``RunResult.metrics``, the same as
in summary.json and as ``hydrocascade analyze`` prints from the log).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hydrocascade.config import ConfigError, load_config
from hydrocascade.runner import run_to_directory


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", help="TOML configuration (default: the paper's run)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a dotted configuration key")
    ap.add_argument("--out", default="runs/script-run", help="run directory")
    ap.add_argument("--duration", type=float, help="simulated seconds")
    ap.add_argument("--no-compensation", action="store_true", help="f_f hat = 0")
    ap.add_argument("--force", action="store_true", help="overwrite a run in --out")
    args = ap.parse_args()

    overrides = list(args.set)
    if args.duration is not None:
        overrides.append(f"simulation.duration={args.duration}")
    if args.no_compensation:
        overrides.append("controller.friction_compensation=false")
    try:
        cfg = load_config(args.config, overrides)
        outcome = run_to_directory(cfg, Path(args.out), force=args.force)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    res = outcome.result
    print(f"{res.status}: {res.t_end:.3f} s simulated in {res.wall_time:.2f} s -> "
          f"{outcome.directory}")
    for joint, m in res.metrics["joints"].items():
        print(f"{joint}: RMS |q - q_d| = {m['rms_error']:.3e} rad, "
              f"max = {m['max_abs_error']:.3e} rad")
        for phase, pm in m["phases"].items():
            print(f"  {phase:>7}: RMS {pm['rms_error']:.3e} rad, max {pm['max_abs_error']:.3e} rad")
        for hold, e in m["steady_state_error"].items():
            print(f"  steady-state error at the end of the {hold}: {e:+.3e} rad")
    for cyl, m in res.metrics["cylinders"].items():
        print(f"{cyl}: peak p_a {m['p_a_max'] / 1e5:.2f} bar, "
              f"peak p_b {m['p_b_max'] / 1e5:.2f} bar, "
              f"friction estimate error RMS {m['friction_estimate_rms_error']:.3g} N")
    print("Lyapunov V (Eq. A11):", json.dumps(res.metrics["lyapunov"]))
    return outcome.exit_code


if __name__ == "__main__":
    sys.exit(main())
