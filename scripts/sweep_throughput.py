"""Runs per minute of ``hydrocascade sweep`` on the paper's 24 s run, without logs.

    python scripts/sweep_throughput.py [--samples N] [--jobs J] [--repeats R]
        [--dt DT --substeps S] [--set KEY=VALUE ...] [--source DIR ...] [--json FILE]

Each measurement is a fresh ``hydrocascade sweep`` command (``--logs none``, local backend,
``--jobs J``) of a study of N samples: a grid over ``controller.gains.K_D`` (150 ... 450)
of the paper experiment in the default configuration (24 s simulated), so it includes
everything a user waits for: starting the workers, the runs, the results table.
"runs/min" is what the command prints (samples over its wall time from the moment the
study starts running, the parent's preparation and the workers' start included, to the
table written); "steady" is J x 60 s over the mean time a
worker spent per sample (the table's ``wall_time``), the rate without the start-up;
"wall" is the whole command, process start and study validation included, and "CPU"
the CPU time of the command and every process it started (the workers), per sample: what
a run costs the machine, which the other jobs of a shared machine change far less than
the wall time (on Linux; elsewhere only the processes the command itself waits for).

``--dt``/``--substeps`` set ``simulation.timestep`` and ``simulation.hydraulic_substeps``
of every run (``--dt 0.001 --substeps 8``: a 1 ms MuJoCo step with 8 hydraulic
sub-steps); ``--set`` any other key. ``--source DIR`` (repeatable) runs the command with
the hydrocascade package of the source tree DIR (``PYTHONPATH=DIR``) instead of the
installed one, to compare two versions on the same machine in one session (``--source
.`` for this checkout; another commit: ``git worktree add /tmp/before <commit>``).

The machine may be shared: the R repeats are interleaved (repeat 1 of every source, then
repeat 2, ...), every figure is the median over them with the range beside it, and the
1-minute load average is taken before each command. A sample that does not end "ok" is
an error (the study must be the run it claims to be).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = """[study]
name = "sweep-throughput"
seed = 0
gain_conditions = true

[[parameter]]
key = "controller.gains.K_D"
range = [150.0, 450.0]
steps = {samples}
"""

RATE = re.compile(r"\(([0-9.]+) runs/min\)")


def _become_subreaper() -> bool:
    """Linux: the processes the commands leave behind (a forkserver and its workers) come
    back to this process, which waits for them, so their CPU time is counted too."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # SUBREAPER
    except (OSError, AttributeError):
        return False


def _reap(timeout: float = 30.0) -> None:
    """Wait for the descendants that outlived the command (they exit with it)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.02)


def measure(tmp: Path, samples: int, jobs: int, overrides: list[str],
            source: str | None) -> dict:
    """One fresh ``hydrocascade sweep`` command; its rates."""
    import csv
    import resource

    spec = tmp / f"study-{samples}.toml"
    spec.write_text(SPEC.format(samples=samples))
    out = tmp / "out"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "hydrocascade.cli", "sweep", str(spec), "--out", str(out),
           "--jobs", str(jobs), "--logs", "none", "--quiet"]
    for o in overrides:
        cmd += ["--set", o]
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(source).resolve()),
                                            *filter(None, [env.get("PYTHONPATH")])])
    load = os.getloadavg()[0]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp)
    wall = time.perf_counter() - t0
    _reap()
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {r.returncode}\n{r.stderr}")
    m = RATE.search(r.stdout)
    if m is None:
        raise RuntimeError(f"no runs/min in the output of {' '.join(cmd)}:\n{r.stdout}")
    with open(out / "results.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    bad = {row["status"] for row in rows} - {"ok"}
    if bad or len(rows) != samples:
        raise RuntimeError(f"{len(rows)} rows, status {bad or 'ok'}: not the study asked for")
    per_run = statistics.fmean(float(row["wall_time"]) for row in rows)
    shutil.rmtree(out, ignore_errors=True)
    return {"per_min": float(m.group(1)), "wall": wall, "per_run": per_run,
            "steady": jobs * 60.0 / per_run, "cpu_per_run": cpu / samples, "load": load}


def _fmt(vals: list[float], digits: int = 1) -> str:
    return (f"{statistics.median(vals):.{digits}f} "
            f"[{min(vals):.{digits}f}-{max(vals):.{digits}f}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=24)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dt", type=float, default=None, help="simulation.timestep [s]")
    ap.add_argument("--substeps", type=int, default=None,
                    help="simulation.hydraulic_substeps")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE")
    ap.add_argument("--source", action="append", default=None, metavar="DIR")
    ap.add_argument("--json", default=None, metavar="FILE", help="every measurement")
    args = ap.parse_args()
    overrides = list(args.overrides)
    if args.dt is not None:
        overrides.append(f"simulation.timestep={args.dt!r}")
    if args.substeps is not None:
        overrides.append(f"simulation.hydraulic_substeps={args.substeps}")
    if not _become_subreaper():
        print("note: the CPU time counts only the processes the command waits for",
              file=sys.stderr)
    sources = args.source or [None]
    results: dict[str, list[dict]] = {str(s): [] for s in sources}
    with tempfile.TemporaryDirectory(prefix="hydrocascade-sweep-throughput-") as d:
        tmp = Path(d)
        for rep in range(args.repeats):
            for s in sources:
                res = measure(tmp, args.samples, args.jobs, overrides, s)
                results[str(s)].append(res)
                print(f"repeat {rep + 1}/{args.repeats} source {s or 'installed'}: "
                      f"{res['per_min']:.1f} runs/min ({res['steady']:.1f} steady, "
                      f"{res['per_run']:.3f} s per run, {res['cpu_per_run']:.3f} s CPU per "
                      f"run, load {res['load']:.2f})",
                      file=sys.stderr, flush=True)
    setting = ", ".join(overrides) or "the default configuration"
    print(f"{args.samples} samples of the paper's 24 s run ({setting}), --logs none, "
          f"--jobs {args.jobs}; {args.repeats} interleaved repeats, median [min-max]; "
          f"{os.cpu_count()} cores")
    print()
    print("| source | runs/min | runs/min steady | s per run in a worker | command wall [s] "
          "| CPU s per run | load before |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for s, rs in results.items():
        print(f"| {s if s != 'None' else 'installed'} | {_fmt([r['per_min'] for r in rs])} "
              f"| {_fmt([r['steady'] for r in rs])} | {_fmt([r['per_run'] for r in rs], 3)} "
              f"| {_fmt([r['wall'] for r in rs], 2)} "
              f"| {_fmt([r['cpu_per_run'] for r in rs], 3)} "
              f"| {_fmt([r['load'] for r in rs], 2)} |")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"samples": args.samples, "jobs": args.jobs, "overrides": overrides,
             "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
