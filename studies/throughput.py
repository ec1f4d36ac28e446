"""Runs per minute of ``hydrocascade sweep`` on this machine, per backend and log level.

    python studies/throughput.py [--samples N] [--full-samples M] [--backends local,ray]
        [--logs none,summary,full] [--jobs 1,2] [--repeats R] [--set KEY=VALUE ...]
        [--source DIR ...]

Each case is a fresh ``hydrocascade sweep`` of studies/throughput.toml (the paper's
24 s experiment, N identical samples; M with ``--logs full``) into its own output
directory, so "runs/min" (N over the wall time of the whole command) includes starting
the workers and, for Ray, the local cluster. "steady" leaves the start-up out: workers
x 60 s over the mean time a worker spent per sample (the results' ``wall_time``
column). ``--set`` goes to every sweep (``--set simulation.timestep=5e-4``: another
step). ``--source DIR`` (repeatable) runs every case with the hydrocascade package of
the source tree DIR instead of the installed one (``PYTHONPATH=DIR``), to compare two
versions of the code on the same machine in one session; give ``--source .`` for this
checkout.

The machine may be shared: the R repeats of every case are interleaved (repeat 1 of
every case and source, then repeat 2, ...), and each figure is the median over them,
with the range of runs/min beside it and the median 1-minute load average before.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(tmp: Path, backend: str, jobs: int, logs: str, samples: int, overrides: list[str],
        source: str | None) -> dict:
    from hydrocascade.studies import read_results

    spec = tmp / f"throughput-{samples}.toml"
    spec.write_text((HERE / "throughput.toml").read_text().replace(
        "samples = 24", f"samples = {samples}"))
    out = tmp / f"{backend}-{jobs}-{logs}"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "hydrocascade.cli", "sweep", str(spec), "--out", str(out),
           "--backend", backend, "--jobs", str(jobs), "--logs", logs, "--quiet"]
    for o in overrides:
        cmd += ["--set", o]
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(source).resolve()),
                                            *filter(None, [env.get("PYTHONPATH")])])
    load = os.getloadavg()[0]  # other work on the machine skews the case
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env, cwd=tmp)
    wall = time.perf_counter() - t0
    cols, _ = read_results(out)
    if set(cols["status"]) != {"ok"}:
        raise RuntimeError(f"{cmd}: not every sample ok ({set(cols['status'])})")
    per_run = sum(cols["wall_time"]) / len(cols["wall_time"])
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1e6
    shutil.rmtree(out, ignore_errors=True)
    return {"wall": wall, "per_min": samples / wall * 60.0, "per_run": per_run,
            "steady": jobs * 60.0 / per_run, "MB": size, "load": load}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=24)
    ap.add_argument("--full-samples", type=int, default=8)
    ap.add_argument("--backends", default="local,ray")
    ap.add_argument("--logs", default="none,summary,full")
    ap.add_argument("--jobs", default="1,2")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE")
    ap.add_argument("--source", action="append", default=None, metavar="DIR")
    a = ap.parse_args()
    sources = a.source or [None]
    cases = [(src, backend, int(jobs), logs)
             for backend in a.backends.split(",") for logs in a.logs.split(",")
             for jobs in a.jobs.split(",") for src in sources]
    got: dict[tuple, list[dict]] = {c: [] for c in cases}
    with tempfile.TemporaryDirectory(prefix="hydrocascade-throughput-") as d:
        for _ in range(a.repeats):
            for c in cases:
                src, backend, jobs, logs = c
                n = a.full_samples if logs == "full" else a.samples
                r = run(Path(d), backend, jobs, logs, n, a.overrides, src)
                got[c].append(r)
                print(f"{src or 'installed'} {backend} {jobs} {logs}: {r['per_min']:.1f} runs/min"
                      f" (load {r['load']:.2f})", file=sys.stderr, flush=True)
    print("| source | backend | workers | --logs | runs | wall [s] | runs/min (with start-up)"
          " | range | s per run in a worker | runs/min steady | MB written | load before |")
    print("|---|---|---:|---|---:|---:|---:|---|---:|---:|---:|---:|")
    for c, rs in got.items():
        src, backend, jobs, logs = c

        def med(k, rs=rs):
            return statistics.median(r[k] for r in rs)
        n = a.full_samples if logs == "full" else a.samples
        lo, hi = min(r["per_min"] for r in rs), max(r["per_min"] for r in rs)
        print(f"| {src or 'installed'} | {backend} | {jobs} | {logs} | {n} | {med('wall'):.1f} | "
              f"{med('per_min'):.1f} | {lo:.0f}-{hi:.0f} | {med('per_run'):.2f} | "
              f"{med('steady'):.1f} | {med('MB'):.0f} | {med('load'):.2f} |", flush=True)


if __name__ == "__main__":
    main()
