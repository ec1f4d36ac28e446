"""``hydrocascade experiment paper``: the paper's section 4, with and without compensation.

Two runs of the paper's experiment on the benchmark rig (``docs/rig.md``),
identical but for ``controller.friction_compensation``:

* ``OUT/with_compensation/``: the cascade controller with the LuGre friction observer;
* ``OUT/without_compensation/``: the same controller with f_f hat = 0.

They run side by side in two worker processes (:func:`hydrocascade.batch.process_pool`
with :func:`hydrocascade.batch.default_context`: forked from this process once it has the
kernels on Linux, otherwise forkserver or spawn, the kernels compiled once, here, while
the workers start) through :func:`hydrocascade.runner.run_to_directory`, each writing a
complete run directory; on a terminal one progress line follows both (the slower of the two),
as ``hydrocascade simulate`` shows one run. Everything after that is computed from
the logs, read back from ``run.mcap`` (nothing is taken from the simulations' memory):

* ``comparison.json`` / ``comparison.md``: RMS and max |q1 - q_d1| over the run and
  per phase (motion, hold, return, rest), the steady-state error at the end of
  each hold, both runs and the ratio without/with;
* the paper's figures: ``fig4_joint_reference.png`` ... ``fig9_tracking_error.png``
  (:data:`hydrocascade.figures.PAPER_FIGURES`);
* the stability monitor of both runs (:mod:`hydrocascade.stability`, docs/stability.md):
  its per-phase reports in ``comparison.json`` (``stability``) and the figure
  ``stability_monitor.png`` (:data:`hydrocascade.figures.STABILITY_FIGURE`).

Library use::

    from pathlib import Path
    from hydrocascade.experiments.paper import run_paper_experiment
    code = run_paper_experiment(Path("/tmp/paper"), ["simulation.duration=12"], force=True)
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import queue as _queue
import sys
import time
from pathlib import Path

from ..config import Config, ConfigError, load_config, load_config_text, to_toml
from ..runner import json_safe

__all__ = ["run_paper_experiment", "comparison", "comparison_markdown", "VARIANTS",
           "PHASES"]

#: run directory name -> the experiment's setting of controller.friction_compensation
VARIANTS = {"with_compensation": True, "without_compensation": False}
PHASES = ("whole", "motion", "hold", "return", "rest")
OUTPUT_FILES = ("comparison.json", "comparison.md")


#: worker: where the run reports its progress (name, simulated time), if anywhere
_progress_queue = None


def _set_progress_queue(q) -> None:
    global _progress_queue
    _progress_queue = q


def _run_variant(name: str, cfg_toml: str, out: str, force: bool, progress=None) -> dict:
    """Worker: one run into its directory, then its log read back from ``run.mcap``.

    Reading the log here lets the two reads run in parallel too; what the parent
    gets is the MCAP's content (``"log"``, a RunLog), not the simulation's memory.
    ``progress(t, total)``: as for ``run_to_directory`` (in a worker: the progress queue).
    """
    from ..report import load_log
    from ..runner import run_to_directory

    q = _progress_queue
    if progress is None and q is not None:
        def progress(t: float, total: float) -> None:
            q.put((name, t))

    cfg = load_config_text(cfg_toml, source=f"{name} configuration")
    outcome = run_to_directory(cfg, Path(out), force=force, progress=progress)
    res = outcome.result
    log = None
    if res.status != "interrupted" and (outcome.directory / "run.mcap").is_file():
        log = load_log(outcome.directory / "run.mcap")
    return {"name": name, "status": res.status, "reason": res.reason, "t_end": res.t_end,
            "wall_time": res.wall_time, "exit_code": outcome.exit_code,
            "directory": str(outcome.directory), "log": log}


def _configs(overrides: list[str]) -> dict[str, Config]:
    user = [o for o in overrides
            if o.split("=", 1)[0].strip() == "controller.friction_compensation"]
    if user:
        raise ConfigError("experiment paper: controller.friction_compensation is set by the "
                          "experiment (one run with, one without); remove --set "
                          f"{user[0]}")
    return {name: load_config(None, list(overrides) +
                              [f"controller.friction_compensation={'true' if on else 'false'}"])
            for name, on in VARIANTS.items()}


def _check_out(out: Path, force: bool) -> None:
    from ..runner import check_out_dir

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    for name in VARIANTS:
        check_out_dir(out / name, force)
    if not force:
        for f in OUTPUT_FILES:
            if (out / f).exists():
                raise ConfigError(f"--out {out}: already holds an experiment ({f}); use --force "
                                  "to overwrite")


# ----------------------------------------------------------------- the comparison
def _ratio(a: float | None, b: float | None) -> float | None:
    """|b| / |a| (without / with): how many times larger the error is without compensation."""
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or a == 0.0:
        return None
    return abs(b) / abs(a)


def comparison(metrics: dict[str, dict], joint: str) -> dict:
    """The comparison of ``metrics`` (variant -> log metrics) on one joint (SI, rad).

    ``{"phases": {phase: {"rms_error"|"max_abs_error": {"with", "without", "ratio"}}},
    "steady_state_error": {"hold"|"rest": {"with", "without", "ratio"}}}``; the
    ratio is |without| / |with|; "whole" is the whole run.
    """
    jw = metrics["with_compensation"]["joints"][joint]
    jo = metrics["without_compensation"]["joints"][joint]
    out: dict = {"joint": joint, "phases": {}, "steady_state_error": {}}
    for ph in PHASES:
        pw = jw if ph == "whole" else jw["phases"].get(ph)
        po = jo if ph == "whole" else jo["phases"].get(ph)
        if pw is None or po is None:
            continue
        out["phases"][ph] = {
            key: {"with": pw[key], "without": po[key], "ratio": _ratio(pw[key], po[key])}
            for key in ("rms_error", "max_abs_error")}
    for ph in ("hold", "rest"):
        a, b = jw["steady_state_error"].get(ph), jo["steady_state_error"].get(ph)
        if a is not None and b is not None:
            out["steady_state_error"][ph] = {"with": a, "without": b, "ratio": _ratio(a, b)}
    return out


def _mrad(x) -> str:
    return "-" if x is None else f"{1e3 * x:.4g}"


def _ratio_txt(r) -> str:
    return "-" if r is None else f"{r:.3g}"


_PHASE_LABEL = {"whole": "whole run", "motion": "motion (outward)", "hold": "hold",
                "return": "return", "rest": "rest"}


def comparison_markdown(comp: dict, runs: dict[str, dict], cfg: Config) -> str:
    """comparison.md: the table of :func:`comparison` in mrad, with the phases' times."""
    tr = cfg.trajectory
    span = {"whole": f"0-{cfg.simulation.duration:g} s", "motion": f"0-{tr.t_move:g} s",
            "hold": f"{tr.t_move:g}-{tr.t_hold:g} s", "return": f"{tr.t_hold:g}-{tr.t_return:g} s",
            "rest": f"{tr.t_return:g}-{cfg.simulation.duration:g} s"}
    lines = [f"# Paper experiment: tracking error of joint 1 ({comp['joint']}), "
             "with and without friction compensation", "",
             "Computed from the logs (run.mcap) of the two runs; errors in mrad "
             "(1 mrad = 1e-3 rad); ratio = without / with.", ""]
    w = "| phase | time | metric | with compensation | without compensation | ratio |"
    lines += [w, "|---|---|---|---:|---:|---:|"]
    for ph, d in comp["phases"].items():
        for key, label in (("rms_error", "RMS abs(q1 - q_d1)"),
                           ("max_abs_error", "max abs(q1 - q_d1)")):
            c = d[key]
            lines.append(f"| {_PHASE_LABEL[ph]} | {span[ph]} | {label} | {_mrad(c['with'])} | "
                         f"{_mrad(c['without'])} | {_ratio_txt(c['ratio'])} |")
    for ph, c in comp["steady_state_error"].items():
        lines.append(f"| {ph} | last 1 s of the {ph} | steady-state error (mean of q1 - q_d1) | "
                     f"{_mrad(c['with'])} | {_mrad(c['without'])} | {_ratio_txt(c['ratio'])} |")
    lines.append("")
    for name, r in runs.items():
        lines.append(f"- `{name}/`: status {r['status']}"
                     + (f" ({r['reason']})" if r.get("reason") else "")
                     + f", {r['t_end']:.3f} s simulated in {r['wall_time']:.2f} s")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------- the experiment
def _run_all(cfgs: dict[str, Config], out: Path, force: bool, parallel: bool,
             beside=None) -> dict[str, dict]:
    """The runs, in two worker processes (``parallel``) or one after the other here;
    ``beside``: the :class:`hydrocascade.batch.Beside` compiling for them, which the pool
    ends once its warm-up is done."""
    from ..batch import default_context, process_pool
    from ..cli import _Progress

    jobs = {name: (name, to_toml(cfg), str(out / name), force) for name, cfg in cfgs.items()}
    total = next(iter(cfgs.values())).simulation.duration
    if not parallel:
        results = {}
        for name, args in jobs.items():
            prog = _Progress(f"experiment paper, {name}")
            try:
                results[name] = _run_variant(*args, progress=prog)
            finally:
                prog.done()
            if results[name]["status"] == "interrupted":
                break
        return results
    prog = _Progress(f"experiment paper, {len(jobs)} runs")
    ctx = default_context()
    q = ctx.Queue() if prog.tty else None
    with process_pool(len(jobs), list(cfgs.values()), mp_context=ctx,
                      initializer=_set_progress_queue, initargs=(q,), beside=beside) as pool:
        futures = {name: pool.submit(_run_variant, *args) for name, args in jobs.items()}
        try:
            if q is not None:
                at = dict.fromkeys(jobs, 0.0)
                try:
                    while not all(f.done() for f in futures.values()):
                        try:
                            name, t = q.get(timeout=0.1)
                        except _queue.Empty:
                            continue
                        at[name] = t
                        prog(min(at.values()), total)
                finally:
                    prog.done()
                while True:  # what is left of the reports: the workers exit unblocked
                    try:
                        q.get_nowait()
                    except _queue.Empty:
                        break
            return {name: f.result() for name, f in futures.items()}
        except KeyboardInterrupt:
            # Ctrl-C reaches the workers too (same process group): their runs close
            # their logs as "interrupted"; wait for that, then report the interruption.
            for f in futures.values():
                f.cancel()
            raise


def run_paper_experiment(out: Path | None, overrides: list[str] | None = None,
                         force: bool = False, parallel: bool = True) -> int:
    """Both runs, the comparison from their logs, the figures; returns the exit status.

    ``out``: output directory (default ``runs/paper-<timestamp>/``). ``overrides``:
    ``--set`` strings applied to both runs. ``parallel``: two worker processes
    (else, and on a single-core machine, one run after the other in this process).
    Bad input raises ConfigError before anything is written. Exit 0; 3 if a run
    diverged (the comparison and figures are still written from what was logged);
    130 if interrupted.
    """
    from ..figures import PAPER_FIGURES, STABILITY_FIGURE, paper_figures, stability_figures
    from ..report import analyze_log, load_log, run_config
    from ..stability import format_report

    overrides = list(overrides or [])
    cfgs = _configs(overrides)
    if out is None:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"paper-{stamp}"
        n = 2
        while out.exists():  # two experiments within one second
            out = Path("runs") / f"paper-{stamp}-{n}"
            n += 1
    out = Path(out)
    _check_out(out, force)
    from ..batch import call_forked, compiling_beside
    from ..sim import Simulation

    parallel = parallel and (os.cpu_count() or 1) >= 2
    # on a cold cache the plant's and the logs' kernels compile in a second process from
    # here on, while this one compiles the controller's (validating) and the loop
    with compiling_beside(list(cfgs.values())) as beside:
        # validate the runs before anything is written (model, initial pose)
        for cfg in cfgs.values():
            Simulation(cfg)

        wall0 = time.perf_counter()
        mode = "in parallel (2 processes)" if parallel else "one after the other"
        print(f"experiment paper: {cfgs['with_compensation'].simulation.duration:g} s "
              f"simulated, with and without friction compensation, {mode} -> {out}",
              flush=True)
        try:
            runs = _run_all(cfgs, out, force, parallel, beside)
        except KeyboardInterrupt:
            print("interrupted: the runs' logs were closed as 'interrupted'", file=sys.stderr)
            return 130
    t_runs = time.perf_counter() - wall0
    for name, r in runs.items():
        print(f"  {name}: {r['status']}, {r['t_end']:.3f} s simulated in {r['wall_time']:.2f} s"
              + (f" ({r['reason']})" if r.get("reason") else ""), flush=True)
    if len(runs) < len(VARIANTS) or any(r["status"] == "interrupted" for r in runs.values()):
        print("interrupted: no comparison written", file=sys.stderr)
        return 130

    # everything below from the logs alone (read back from run.mcap by the workers)
    logs = {name: runs[name].pop("log") or load_log(out / name / "run.mcap")
            for name in VARIANTS}
    analysed = {name: analyze_log(log) for name, log in logs.items()}
    metrics = {name: a["metrics"] for name, a in analysed.items()}
    cfg_with = run_config(logs["with_compensation"])
    joint = logs["with_compensation"].joint_names[0]
    comp = comparison(metrics, joint)
    for name in runs:  # the status as the log records it
        runs[name]["status"] = analysed[name]["status"]
    md = comparison_markdown(comp, runs, cfg_with)
    doc = {"experiment": "paper", "overrides": overrides, "joint": joint,
           "units": "rad; ratio = |without| / |with|",
           "runs": {name: {k: v for k, v in r.items() if k != "name"}
                    for name, r in runs.items()},
           "comparison": comp, "metrics": metrics,
           "wall_time": {"runs": t_runs, "parallel": parallel}}
    n = len(logs["with_compensation"])
    # the stability monitor of both runs (docs/stability.md): per-phase reports and a
    # figure, drawn on the second core while this process draws the paper's figures
    stab = {name: analysed[name].get("stability") for name in VARIANTS}
    doc["stability"] = stab
    monitored = all(stab.values())
    monitor = [(name.replace("_", " "), logs[name]) for name in VARIANTS]
    drawing = call_forked(stability_figures, monitor, cfg_with, out) if monitored else None
    try:
        figs = paper_figures(logs["with_compensation"], logs["without_compensation"],
                             cfg_with, out, stride=max(1, n // 4000))
        doc["figures"] = [p.name for p in figs]
        if monitored:
            if drawing is not None and drawing.wait():
                doc["stability_figure"] = STABILITY_FIGURE
            else:  # no second core, or the copy failed (its error, if any, again here)
                doc["stability_figure"] = stability_figures(monitor, cfg_with, out).name
    finally:
        if drawing is not None:
            drawing.stop()
    doc["wall_time"]["total"] = time.perf_counter() - wall0
    (out / "comparison.md").write_text(md, encoding="utf-8")
    (out / "comparison.json").write_text(json.dumps(json_safe(doc), indent=2) + "\n",
                                         encoding="utf-8")
    print()
    print(md)
    for name, rep_ in stab.items():
        if rep_:
            print(f"stability monitor, {name} (docs/stability.md):")
            print("\n".join(f"  {line}" for line in format_report(rep_).splitlines()))
    names = [*PAPER_FIGURES] + ([doc["stability_figure"]] if "stability_figure" in doc else [])
    print(f"runs and log read-back {t_runs:.1f} s; wrote {out / 'comparison.md'}, "
          f"{out / 'comparison.json'} and {len(names)} figures ({', '.join(names)}) in "
          f"{doc['wall_time']['total']:.1f} s")
    if any(r["status"] == "diverged" for r in runs.values()):
        return 3
    return 0
