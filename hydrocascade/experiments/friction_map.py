"""``hydrocascade experiment friction-map``: the paper's static friction map (Fig. 7), simulated.

Closed-loop constant-velocity runs of cylinder 1 (elbow locked, as in the
paper) over a grid of speeds in both directions, log-spaced from 0.5 mm/s
(deep in the Stribeck region, v_s = 5 mm/s) to 50 mm/s. Each run is an
ordinary run directory (``OUT/runs/<name>/``: run.mcap, run.rrd, config.toml,
summary.json, :func:`hydrocascade.runner.run_to_directory`) with
``trajectory.kind = "cylinder_velocity"``: joint 1 moves so that the cylinder
speed ramps smoothly to the target and stays constant. The cascade controller
runs without friction compensation (nothing is known about the friction yet;
its PD action rejects the friction as a constant disturbance, so the speed
is tracked exactly in steady state).

From each log, as an experimenter would (:mod:`hydrocascade.identification`):
the friction force f_f = f_H - (J-bar^T)^-1 (H qddot + C qdot + G) from the
*measured* chamber pressures and joint angle/velocity and the arm's model,
averaged over the steady window (after the piston has travelled 2 mm at the
target speed, at least 1 s); the velocity is the stroke travelled over the
window (encoder) divided by its length. Per direction, F_c, F_s, v_s and
sigma2 of |f| = g_ss(v) + sigma2 |v| are fitted by bounded least squares
(standard errors from the Jacobian). Written beside the runs:

* ``friction_map.json``: the points; per direction ``"+"`` and ``"-"`` the fitted
  ``F_c``, ``F_s``, ``v_s``, ``sigma2``, their standard errors, the true values
  and the errors in %;
* ``friction_map.md``: the same as a table;
* ``friction_map.png``: points, fitted curves and the true curve (Fig. 7), on a
  linear and on a logarithmic velocity axis.

The runs go through a pool of 2 worker processes
(:func:`hydrocascade.batch.process_pool`: the kernels are compiled once, before the
workers' first run), each run also reduced to its point in the worker (log read back
from run.mcap).
``--quick`` runs a reduced grid (6 speeds per direction, shorter windows).
``--set`` applies to every run (for example the sensor models, ``sensors.*``);
the keys the experiment sets itself (``trajectory.*``, ``simulation.duration``,
``arm.elbow_locked``) are refused.
"""

from __future__ import annotations

import datetime as _dt
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..config import Config, ConfigError, load_config, load_config_text, to_toml
from ..runner import json_safe

__all__ = ["run_friction_map", "velocity_grid", "run_plan", "PARAMS"]

PARAMS = ("F_c", "F_s", "v_s", "sigma2")
OUTPUT_FILES = ("friction_map.json", "friction_map.md", "friction_map.png")
#: keys the identification experiments set themselves
RESERVED_PREFIXES = ("trajectory.", "simulation.duration", "arm.elbow_locked", "scenario")
STROKE_MARGIN = 0.02  # m kept clear of each end stop


# ------------------------------------------------------------------ shared plumbing
def check_overrides(overrides: list[str], experiment: str) -> None:
    """Refuse --set keys that the experiment sets itself (exit 2)."""
    for o in overrides:
        key = o.split("=", 1)[0].strip()
        if any(key == p.rstrip(".") or key.startswith(p) for p in RESERVED_PREFIXES):
            raise ConfigError(f"experiment {experiment}: --set {o}: {key} is set by the "
                              f"experiment (reserved: trajectory.*, simulation.duration, "
                              f"arm.elbow_locked, scenario)")


def default_out(prefix: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path("runs") / f"{prefix}-{stamp}"
    n = 2
    while out.exists():
        out = Path("runs") / f"{prefix}-{stamp}-{n}"
        n += 1
    return out


def check_out(out: Path, names: list[str], outputs: tuple[str, ...], force: bool) -> None:
    from ..runner import check_out_dir

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    for name in names:
        check_out_dir(out / "runs" / name, force)
    if not force:
        for f in outputs:
            if (out / f).exists():
                raise ConfigError(f"--out {out}: already holds an experiment ({f}); use "
                                  "--force to overwrite")


def run_pool(worker, jobs: dict[str, tuple], workers: int = 2,
             warm: Config | list[Config] | None = None) -> dict[str, dict]:
    """Run ``worker(*args)`` for every job in a process pool; results by job name.

    ``warm``: the configuration(s) of the runs, whose kernels are compiled once before
    the workers start (:func:`hydrocascade.batch.process_pool`).
    """
    from ..batch import process_pool

    if workers <= 1:
        out = {}
        for name, args in jobs.items():
            out[name] = worker(*args)
            if out[name]["status"] == "interrupted":
                raise KeyboardInterrupt
        return out
    with process_pool(workers, warm) as pool:
        futures = {name: pool.submit(worker, *args) for name, args in jobs.items()}
        try:
            out = {name: f.result() for name, f in futures.items()}
        except KeyboardInterrupt:
            for f in futures.values():
                f.cancel()
            raise
    if any(r["status"] == "interrupted" for r in out.values()):
        raise KeyboardInterrupt
    return out




def pct(est: float, true: float) -> float:
    return 100.0 * (est - true) / true if true else float("nan")


# ------------------------------------------------------------------ the plan
def velocity_grid(quick: bool = False) -> list[float]:
    """Signed target speeds (m/s): log-spaced 0.5 ... 50 mm/s in each direction."""
    mags = np.geomspace(5e-4, 5e-2, 6 if quick else 12)
    return [float(v) for v in mags] + [float(-v) for v in mags]


def _timing(v: float, quick: bool) -> tuple[float, float, float]:
    """(t_ramp, settle, window) in s for target speed v: settle after 2 mm of travel."""
    a = abs(v)
    t_ramp = 0.3
    settle = max(1.0, (1.5e-3 if quick else 2e-3) / a)
    window = min(max((1e-3 if quick else 2e-3) / a, 1.0), 1.5 if quick else 3.0)
    return t_ramp, settle, window


def run_name(k: int, v: float) -> str:
    return f"{'plus' if v > 0 else 'minus'}_{k:02d}_{abs(v) * 1e3:.3g}mm_s"


def run_plan(overrides: list[str], quick: bool = False,
             velocities: list[float] | None = None) -> dict[str, dict]:
    """name -> {"velocity", "window", "config"} for every run of the grid."""
    from ..identification import q_of_y

    check_overrides(overrides, "friction-map")
    base = load_config(None, list(overrides))
    if not base.arm.elbow_locked:
        raise ConfigError("experiment friction-map: needs arm.elbow_locked = true")
    stroke = base.cylinder.stroke
    plan = {}
    vs = velocities if velocities is not None else velocity_grid(quick)
    for k, v in enumerate(vs):
        if v == 0.0:
            raise ConfigError("experiment friction-map: a target speed of 0 m/s")
        t_ramp, settle, window = _timing(v, quick)
        t_const = settle + window + 0.05
        y0 = STROKE_MARGIN if v > 0 else stroke - STROKE_MARGIN
        q0 = q_of_y(base, y0, near=base.trajectory.q_start)
        ov = list(overrides) + [
            "scenario=friction-map", "trajectory.kind=cylinder_velocity",
            f"trajectory.ydot={v!r}", f"trajectory.q_start={q0!r}",
            f"trajectory.t_ramp={t_ramp!r}", f"trajectory.t_constant={t_const!r}",
            f"simulation.duration={t_ramp + t_const + 0.05!r}"]
        if not any(o.split("=", 1)[0].strip() == "controller.friction_compensation"
                   for o in overrides):
            ov.append("controller.friction_compensation=false")
        cfg = load_config(None, ov)
        t0 = t_ramp + settle
        plan[run_name(k, v)] = {"velocity": v, "window": (t0, t0 + window), "config": cfg}
    return plan


# ------------------------------------------------------------------ worker
def _worker(name: str, cfg_toml: str, out: str, force: bool, window: tuple[float, float],
            target: float) -> dict:
    """One run into its directory, then its steady point from the log (run.mcap)."""
    from ..identification import friction_from_log, steady_point
    from ..logs import load_run
    from ..runner import run_to_directory

    cfg = load_config_text(cfg_toml, source=f"{name} configuration")
    outcome = run_to_directory(cfg, Path(out), force=force, handle_signals=False)
    res = outcome.result
    rec = {"name": name, "status": res.status, "reason": res.reason, "t_end": res.t_end,
           "wall_time": res.wall_time, "directory": str(outcome.directory),
           "target_velocity": target}
    if res.status != "ok":
        return rec
    run = load_run(Path(out) / "run.mcap")
    t0, t1 = window
    s = friction_from_log(run, t_min=t0 - 0.05, t_max=t1 + 0.05)
    pt = steady_point(s, t0, t1)
    # what the controller was asked to track (guards against a controller that ignores
    # trajectory.kind): the logged reference speed over the window
    ctl_ref = run.topics["/arm/state"]["qdot_desired"][:, 0]
    sel = (run.time >= t0) & (run.time <= t1)
    from ..trajectory import make_trajectory

    traj = make_trajectory(cfg, 1)
    idx = np.flatnonzero(sel)[::20]
    ref = np.array([traj.joint1(float(run.time[i]))[1] for i in idx])
    ref_err = float(np.max(np.abs(ctl_ref[idx] - ref)))
    rec.update(pt)
    rec["reference_mismatch"] = ref_err
    return rec


# ------------------------------------------------------------------ analysis
def fit_directions(points: list[dict], cfg: Config) -> dict:
    """Per direction the fit, the truth and the errors (%) of F_c, F_s, v_s, sigma2."""
    from ..identification import fit_static_map

    out = {}
    for d, fs in (("+", cfg.friction.plus), ("-", cfg.friction.minus)):
        pts = [p for p in points if (p["velocity"] > 0) == (d == "+")]
        rec: dict = {"points": len(pts)}
        true = {k: float(getattr(fs, k)) for k in PARAMS}
        rec["true"] = true
        if len(pts) < 4:
            rec["error"] = f"{len(pts)} points: at least 4 are needed for the fit"
            out[d] = rec
            continue
        fit = fit_static_map([p["velocity"] for p in pts], [p["friction"] for p in pts])
        for k in PARAMS:
            rec[k] = fit["params"][k]
        rec["stderr"] = fit["stderr"]
        rec["error_percent"] = {k: pct(fit["params"][k], true[k]) for k in PARAMS}
        rec["fit"] = {k: v for k, v in fit.items() if k not in ("params", "stderr")}
        out[d] = rec
    return out


def markdown(doc: dict) -> str:
    lines = [f"# Static friction map ({doc['grid']['points']} runs, sensors: "
             f"{doc['sensors']})", "",
             "Fit of |f| = F_c + (F_s - F_c) exp(-(v/v_s)^2) + sigma2 |v| per direction to the "
             "friction measured from the chamber pressures and the arm's model.", "",
             "| direction | parameter | fitted | std. error | true | error % |",
             "|---|---|---:|---:|---:|---:|"]
    units = {"F_c": ("N", 1.0), "F_s": ("N", 1.0), "v_s": ("mm/s", 1e3),
             "sigma2": ("N s/m", 1.0)}
    for d in ("+", "-"):
        r = doc.get(d, {})
        if "F_c" not in r:
            lines.append(f"| {d} | - | {r.get('error', 'no fit')} | | | |")
            continue
        for k in PARAMS:
            u, s = units[k]
            lines.append(f"| {d} | {k} [{u}] | {r[k] * s:.4g} | {r['stderr'][k] * s:.2g} | "
                         f"{r['true'][k] * s:.4g} | {r['error_percent'][k]:+.2f} |")
    lines += ["", "| run | v [mm/s] | f measured [N] | f true mean [N] | difference [N] |",
              "|---|---:|---:|---:|---:|"]
    for p in doc["points"]:
        lines.append(f"| {p['name']} | {p['velocity'] * 1e3:.4g} | {p['friction']:.3f} | "
                     f"{p.get('friction_true_mean', float('nan')):.3f} | "
                     f"{p['friction'] - p.get('friction_true_mean', float('nan')):+.3f} |")
    w = doc["wall_time"]
    lines += ["", f"Wall time: {w['total']:.1f} s ({w['runs']:.1f} s for the runs, "
              f"{w['workers']} worker processes)."]
    return "\n".join(lines) + "\n"


def plot(doc: dict, cfg: Config, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..identification import true_static_force

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.8))
    pts = doc["points"]
    colours = {"+": "tab:blue", "-": "tab:red"}
    for d, fs in (("+", cfg.friction.plus), ("-", cfg.friction.minus)):
        sgn = 1.0 if d == "+" else -1.0
        pp = [p for p in pts if (p["velocity"] > 0) == (d == "+")]
        v = np.array([p["velocity"] for p in pp])
        f = np.array([p["friction"] for p in pp])
        vmax = max(5e-2, float(np.max(np.abs(v))) if len(v) else 5e-2)
        grid = np.geomspace(2e-4, vmax * 1.1, 400)
        true = true_static_force(grid, fs)
        c = colours[d]
        ax1.plot(sgn * grid * 1e3, sgn * true, "k--", lw=1,
                 label="true g_ss + sigma2 v" if d == "+" else None)
        ax2.plot(grid * 1e3, true, "--", color=c, lw=1, label=f"true ({d})")
        r = doc.get(d, {})
        if "F_c" in r:
            fit = (r["F_c"] + (r["F_s"] - r["F_c"]) * np.exp(-(grid / r["v_s"]) ** 2)
                   + r["sigma2"] * grid)
            ax1.plot(sgn * grid * 1e3, sgn * fit, "-", color=c, lw=1.5, label=f"fit ({d})")
            ax2.plot(grid * 1e3, fit, "-", color=c, lw=1.5, label=f"fit ({d})")
        ax1.plot(v * 1e3, f, "o", color=c, ms=5, label=f"measured ({d})")
        ax2.plot(np.abs(v) * 1e3, np.abs(f), "o", color=c, ms=5)
    ax1.axhline(0, color="0.7", lw=0.5)
    ax1.axvline(0, color="0.7", lw=0.5)
    ax1.set_xlabel("cylinder velocity ydot [mm/s]")
    ax1.set_ylabel("friction force f_f [N]")
    ax1.set_title("Static friction map, cylinder 1 (paper Fig. 7)")
    ax1.legend(fontsize=8, loc="upper left")
    ax2.set_xscale("log")
    ax2.set_xlabel("|ydot| [mm/s] (log)")
    ax2.set_ylabel("|f_f| [N]")
    ax2.set_title("Stribeck region, both directions")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sensors_label(cfg: Config) -> str:
    from ..sensors import Sensors

    s = cfg.sensors
    if Sensors(s, 1.0 / cfg.controller.rate, 1, 1).ideal:
        return "ideal"
    return (f"encoder {s.encoder_counts} counts/rev, velocity filter {s.velocity_filter:g} Hz, "
            f"pressure noise {s.pressure_noise / 1e5:g} bar, offset {s.pressure_offset / 1e5:g}"
            f" bar, range {s.pressure_range / 1e5:g} bar, delay {s.delay_samples}, "
            f"seed {s.seed}")


# ------------------------------------------------------------------ the experiment
def run_friction_map(out: Path | None, overrides: list[str] | None = None, force: bool = False,
                     quick: bool = False, workers: int = 2,
                     velocities: list[float] | None = None) -> int:
    """The grid of runs, the points from their logs, the fits and the figure; exit status.

    Bad input raises ConfigError before anything is written. Exit 0; 3 if a run diverged
    (the map is fitted to the others); 130 if interrupted.
    """
    from ..sim import Simulation

    overrides = list(overrides or [])
    plan = run_plan(overrides, quick, velocities)
    out = Path(out) if out is not None else default_out("friction-map")
    check_out(out, list(plan), OUTPUT_FILES, force)
    for p in plan.values():  # model, initial pose, reference: before anything is written
        Simulation(p["config"])
    cfg0 = next(iter(plan.values()))["config"]
    wall0 = time.perf_counter()
    print(f"experiment friction-map: {len(plan)} constant-velocity runs of cylinder 1 "
          f"({'quick' if quick else 'full'} grid), {workers} worker processes -> {out}",
          flush=True)
    jobs = {name: (name, to_toml(p["config"]), str(out / "runs" / name), force, p["window"],
                   p["velocity"]) for name, p in plan.items()}
    try:
        results = run_pool(_worker, jobs, workers, warm=[p["config"] for p in plan.values()])
    except KeyboardInterrupt:
        print("interrupted: the runs' logs were closed as 'interrupted'; no map written",
              file=sys.stderr)
        return 130
    t_runs = time.perf_counter() - wall0
    points = []
    diverged = []
    for name, r in results.items():
        if r["status"] != "ok":
            diverged.append(name)
            print(f"  {name}: {r['status']} ({r.get('reason')})", file=sys.stderr)
            continue
        if r.get("reference_mismatch", 0.0) > 1e-9:
            raise RuntimeError(f"{name}: the controller did not track the cylinder_velocity "
                               f"reference (|qdot_d error| = {r['reference_mismatch']:.3g})")
        points.append(r)
        print(f"  {name}: v = {r['velocity'] * 1e3:+8.4f} mm/s, f_f = {r['friction']:+9.3f} N"
              f" (true {r.get('friction_true_mean', float('nan')):+9.3f} N), "
              f"{r['wall_time']:.1f} s", flush=True)
    doc: dict = {"experiment": "friction-map", "overrides": overrides, "quick": quick,
                 "sensors": sensors_label(cfg0),
                 "model": "|f| = F_c + (F_s - F_c) exp(-(v/v_s)^2) + sigma2 |v| per direction",
                 "units": {"F_c": "N", "F_s": "N", "v_s": "m/s", "sigma2": "N s/m",
                           "velocity": "m/s", "friction": "N"},
                 "grid": {"points": len(plan), "velocities": [p["velocity"]
                                                              for p in plan.values()]},
                 "points": sorted(points, key=lambda p: p["velocity"]),
                 "diverged": diverged}
    doc.update(fit_directions(doc["points"], cfg0))
    doc["wall_time"] = {"runs": t_runs, "workers": workers}
    plot(doc, cfg0, out / "friction_map.png")
    doc["wall_time"]["total"] = time.perf_counter() - wall0
    md = markdown(doc)
    (out / "friction_map.md").write_text(md, encoding="utf-8")
    (out / "friction_map.json").write_text(json.dumps(json_safe(doc), indent=2) + "\n",
                                           encoding="utf-8")
    print()
    print(md)
    print(f"wrote {out / 'friction_map.json'}, friction_map.md and friction_map.png in "
          f"{doc['wall_time']['total']:.1f} s")
    return 3 if diverged else 0
