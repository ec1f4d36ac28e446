"""``hydrocascade compare``: several controllers on one rig, reference and sensor set, across
conditions, through the sweep machinery (local processes or Ray), into a report.

Every (controller, condition) pair is one sample of a study (:class:`CompareStudy`, run by
:func:`hydrocascade.studies.run_study`: the same journal, resume, workers and results
table). A controller is a set of overrides (``controller.kind`` and its parameters), a
condition is a set of overrides plus model error: plant keys scaled by a factor while the
controller keeps believing the base value (``controller.model_error``). The output
directory holds the study (``results.parquet``, ``rows.jsonl``, ``runs/NNNNN/`` with each
run's ``run.mcap``) and:

* ``compare.json``: per condition and controller the status, per joint the RMS and max
  |q - q_d| over the run and per phase and the standing error of each hold (mean of
  q - q_d over its last second), per cylinder the valve activity (command travel), the
  hydraulic energy drawn from the supply and the valve reversals (chatter), and the
  diverged runs;
* ``compare.md``: the same as tables (errors in mrad);
* ``figures/``: the error traces of every condition side by side, and a bar chart per
  metric.

docs/controllers.md shows the comparison on the paper rig and what it finds.
"""

from __future__ import annotations

import copy
import json
import math
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import ConfigError, apply_overrides, config_from_dict, load_config, to_dict, to_toml
from .studies import Parameter, Sample, Study, run_study
from .studies.spec import _get, _set

__all__ = ["CONTROLLERS", "CONDITIONS", "CompareStudy", "load_comparison", "run_compare",
           "compare_main", "METRICS"]

#: the controllers ``compare`` knows by name: (what it is, its overrides)
CONTROLLERS: dict[str, tuple[str, list[str]]] = {
    "cascade": ("the paper's cascade with the LuGre friction observer",
                ["controller.kind='cascade'"]),
    "cascade_nocomp": ("the paper's cascade without friction compensation",
                       ["controller.kind='cascade'", "controller.friction_compensation=false"]),
    "cascade_static": ("the cascade with a static Stribeck friction feed-forward",
                       ["controller.kind='cascade_static'"]),
    "cascade_lischinsky": ("the cascade with the observer's correction term off (K_obs = 0)",
                           ["controller.kind='cascade_lischinsky'"]),
    "cascade_adaptive": ("the cascade with an adaptive friction level",
                         ["controller.kind='cascade_adaptive'"]),
    "pid": ("joint PID + velocity feed-forward + dead-zone inverse (industrial)",
            ["controller.kind='pid'"]),
    "backstepping": ("backstepping with the model-based df_Hd/dt, no friction model",
                     ["controller.kind='backstepping'"]),
}

#: the conditions ``compare`` knows by name: (what it is, overrides, plant factors); a
#: plant factor scales a plant key of the rig while the controller believes the base value
CONDITIONS: dict[str, tuple[str, list[str], dict[str, float]]] = {
    "ideal": ("ideal sensors, the controller's model exact", [], {}),
    "sensors": ("realistic sensors: 20000-count encoder, 50 Hz velocity filter, 0.02 bar "
                "pressure noise, 0-100 bar range",
                ["sensors.encoder_counts=20000", "sensors.velocity_filter=50.0",
                 "sensors.pressure_noise=2000.0", "sensors.pressure_range=100e5"], {}),
    "payload": ("a payload the controller does not know: link 2 (the locked forearm) 50 % "
                "heavier", [], {"arm.link2.mass": 1.5}),
    "friction": ("30 % more Coulomb and static friction than the controller's model", [],
                 {"friction.plus.F_c": 1.3, "friction.plus.F_s": 1.3,
                  "friction.minus.F_c": 1.3, "friction.minus.F_s": 1.3}),
    "deadzone": ("a valve overlap 30 % wider than the controller's model", [],
                 {"valve.deadzone_lower": 1.3, "valve.deadzone_upper": 1.3}),
    "disturbance": ("a push: 20 N m on joint 1 from 8 to 9 s (in the hold), then released",
                    ["disturbance.joint_force=[20.0]", "disturbance.t_start=8.0",
                     "disturbance.t_end=9.0"], {}),
}

#: the metrics of the bar charts and the summary: (key in compare.json, label, unit, scale)
METRICS = [
    ("rms_error", "RMS |q - q_d| over the run", "mrad", 1e3),
    ("max_abs_error", "max |q - q_d|", "mrad", 1e3),
    ("standing_error", "largest |standing error| of the holds", "mrad", 1e3),
    ("command_travel", "valve command travel", "V/s", 1.0),
    ("supply_energy", "hydraulic energy from the supply", "J", 1.0),
    ("valve_reversals", "valve reversals (chatter)", "1", 1.0),
]


@dataclass
class Entry:
    name: str
    description: str
    overrides: list[str]
    plant: dict[str, float]


class CompareStudy(Study):
    """A study whose samples are the (controller, condition) pairs, controller slowest."""

    entries: tuple[list[Entry], list[Entry]] = ([], [])

    def sample(self, index: int) -> Sample:
        controllers, conditions = self.entries
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} of a comparison of {len(self)}")
        ci, ki = divmod(index, len(conditions))
        ctl, cond = controllers[ci], conditions[ki]
        data = copy.deepcopy(self.base_data)
        data = apply_overrides(data, ctl.overrides + cond.overrides)
        err = data["controller"].setdefault("model_error", {})
        for key, factor in cond.plant.items():
            base = _get(self.base_data, key)
            _set(data, key, factor * base)
            err.setdefault(key, base)
        data["sensors"]["seed"] = self.seed  # one noise sequence for every controller
        try:
            cfg = config_from_dict(data)
        except ConfigError as e:
            raise ConfigError(f"controller {ctl.name!r}, condition {cond.name!r}: {e}") from None
        return Sample(index, index, 0, self.seed, {"controller": ctl.name, "condition": cond.name},
                      cfg, to_toml(cfg))


def _entries(kind: str, names, known: dict) -> list[Entry]:
    out = []
    for n in names:
        if n not in known:
            raise ConfigError(f"--{kind}s: unknown {kind} {n!r} (known: {', '.join(known)}; or "
                              f"define it in a compare spec's [[{kind}]] table)")
        desc, over, *rest = known[n]
        out.append(Entry(n, desc, list(over), dict(rest[0]) if rest else {}))
    return out


def _chosen(kind: str, names, raw: dict, source: str, known: dict) -> list[Entry]:
    """The ``kind`` entries of a comparison: the ones named on the command line, else the
    spec's ``[[kind]]`` tables, else every known one."""
    if names is not None:
        return _entries(kind, names, known)
    if kind in raw:
        return _spec_entries(kind, raw[kind], source)
    return _entries(kind, list(known), known)


def _spec_entries(kind: str, raw, source: str) -> list[Entry]:
    if not isinstance(raw, list):
        raise ConfigError(f"{source}: [[{kind}]] must be tables")
    out = []
    allowed = ("name", "description", "set", "plant")
    for i, t in enumerate(raw):
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise ConfigError(f"{source}: [[{kind}]] {i + 1} needs name = \"...\"")
        for k in t:
            if k not in allowed:
                raise ConfigError(f"{source}: [[{kind}]] {t['name']!r}: unknown key {k!r} "
                                  f"(allowed: {', '.join(allowed)})")
        known = (CONTROLLERS if kind == "controller" else CONDITIONS).get(t["name"])
        sets = t.get("set", {})
        plant = t.get("plant", {})
        if not isinstance(sets, dict) or not isinstance(plant, dict):
            raise ConfigError(f"{source}: [[{kind}]] {t['name']!r}: set and plant are tables of "
                              "dotted keys")
        if known is not None and not sets and not plant:
            desc, over, *rest = known
            out.append(Entry(t["name"], t.get("description", desc), list(over),
                             dict(rest[0]) if rest else {}))
            continue
        from .studies.spec import _toml_value

        over = [f"{k}={_toml_value(v)}" for k, v in sets.items()]
        for k, v in plant.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{source}: [[{kind}]] {t['name']!r}: plant.{k} = {v!r}: a "
                                  "factor (a finite number) of the base value")
        out.append(Entry(t["name"], str(t.get("description", "")), over,
                         {k: float(v) for k, v in plant.items()}))
    names = [e.name for e in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: [[{kind}]] names must be unique, got {names}")
    return out


def load_comparison(spec: str | Path | None = None, *, controllers: list[str] | None = None,
                    conditions: list[str] | None = None, overrides: list[str] | None = None,
                    name: str | None = None, seed: int = 0) -> CompareStudy:
    """The comparison to run: a spec file (``[compare]``, ``[base]``, ``[[controller]]``,
    ``[[condition]]``), or the named controllers and conditions (default: all) on the base
    configuration with ``overrides``. Every sample is validated before anything runs."""
    raw: dict = {}
    text = ""
    source = "<compare>"
    if spec is not None:
        from .config import read_input_file

        text = read_input_file(spec, "compare spec")
        source = str(spec)
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{spec}: not valid TOML: {e}") from None
        for k in raw:
            if k not in ("compare", "base", "controller", "condition"):
                raise ConfigError(f"{spec}: unknown table [{k}] (allowed: compare, base, "
                                  "controller, condition)")
    meta = raw.get("compare", {})
    base_t = raw.get("base", {})
    over: list[str] = []
    from .studies.spec import _flatten_set, _toml_value

    for k, v in _flatten_set(base_t.get("set", {})):
        over.append(f"{k}={_toml_value(v)}")
    over += list(overrides or [])
    cfg_path = base_t.get("config")
    if cfg_path is not None and spec is not None and not Path(cfg_path).is_absolute():
        cfg_path = Path(spec).parent / cfg_path
    try:
        base = load_config(cfg_path, over)
    except ConfigError as e:
        raise ConfigError(f"[base]: {e}") from None
    ctl = _chosen("controller", controllers, raw, source, CONTROLLERS)
    cond = _chosen("condition", conditions, raw, source, CONDITIONS)
    if not ctl or not cond:
        raise ConfigError("a comparison needs at least one controller and one condition")
    for c in cond:
        for key in c.plant:
            try:
                v = _get(to_dict(base), key)
            except (KeyError, TypeError):
                raise ConfigError(f"condition {c.name!r}: plant key {key!r} is not a "
                                  "configuration key (hydrocascade config lists them)") from None
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"condition {c.name!r}: plant key {key!r} is not a number")
        if c.plant and "arm.link2.mass" in c.plant and base.arm.geometry != "lasship":
            raise ConfigError(f"condition {c.name!r}: scales arm.link2.mass, a key of the "
                              "paper's arm (arm.geometry = 'lasship'); this rig keeps its own "
                              "masses in its MJCF")
    study = CompareStudy(
        name=str(meta.get("name", name or f"compare-{base.rig if '/' not in base.rig else 'rig'}")),
        seed=int(meta.get("seed", seed)), n_draws=1, paired=True, sensor_seed=False,
        gain_conditions=False,
        parameters=[Parameter("controller", ("controller.kind",), values=[c.name for c in ctl]),
                    Parameter("condition", ("condition",), values=[c.name for c in cond])],
        base=base, base_data=to_dict(base), plots=[], spec_text=text or _spec_text(ctl, cond),
        spec_path=Path(spec) if spec is not None else None,
        description=str(meta.get("description", "")))
    study.entries = (ctl, cond)
    study.samples()  # every configuration checked now
    return study


def _spec_text(ctl: list[Entry], cond: list[Entry]) -> str:
    """The comparison as a spec (what study.toml records)."""
    import tomli_w

    def table(e: Entry) -> dict:
        sets = {}
        for o in e.overrides:
            k, v = o.split("=", 1)
            sets[k] = tomllib.loads(f"v = {v}")["v"]
        t: dict = {"name": e.name, "description": e.description, "set": sets}
        if e.plant:
            t["plant"] = dict(e.plant)
        return t

    return tomli_w.dumps({"controller": [table(e) for e in ctl],
                          "condition": [table(e) for e in cond]})


# ------------------------------------------------------------------------ the report
def _row_metrics(row: dict, joints: list[str], cyls: list[str], phases: list[str]) -> dict:
    def num(key):
        v = row.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None

    out: dict = {"status": row.get("status"), "reason": row.get("reason"), "joints": {},
                 "cylinders": {}}
    for j in joints:
        p = f"joints.{j}."
        holds = {h: num(f"{p}steady_state_error.{h}") for h in ("hold", "rest")
                 if num(f"{p}steady_state_error.{h}") is not None}
        out["joints"][j] = {
            "rms_error": num(p + "rms_error"), "max_abs_error": num(p + "max_abs_error"),
            "phases": {ph: {"rms_error": num(f"{p}phases.{ph}.rms_error"),
                            "max_abs_error": num(f"{p}phases.{ph}.max_abs_error")}
                       for ph in phases if num(f"{p}phases.{ph}.rms_error") is not None},
            "standing_error": holds}
    for c in cyls:
        p = f"cylinders.{c}."
        out["cylinders"][c] = {k: num(p + k) for k in
                               ("supply_energy", "valve_reversals", "command_travel",
                                "valve_saturation_time")}
    out["totals"] = {k: num(f"activity.{k}") for k in
                     ("supply_energy", "valve_reversals", "command_travel")}
    return out


def _value(m: dict, metric: str) -> float | None:
    """One number per (controller, condition) for the bar charts and the summary."""
    if m["status"] != "ok":
        return None
    if metric in ("rms_error", "max_abs_error"):
        vals = [j[metric] for j in m["joints"].values() if j[metric] is not None]
        return max(vals) if vals else None
    if metric == "standing_error":
        vals = [abs(v) for j in m["joints"].values() for v in j["standing_error"].values()]
        return max(vals) if vals else None
    return m["totals"].get(metric)


def build_report(study: CompareStudy, rows: list[dict]) -> dict:
    """compare.json's content from the study's result rows."""
    controllers, conditions = study.entries
    base = study.base
    from .trajectory import phases as task_phases

    phases = [p[0] for p in task_phases(base)]
    by = {(r.get("controller"), r.get("condition")): r for r in rows}
    # model order: the order of the metric columns
    joints = list(dict.fromkeys(k.split(".")[1] for r in rows for k in r
                                if k.startswith("joints.") and k.endswith(".rms_error")
                                and k.count(".") == 2))
    cyls = list(dict.fromkeys(k.split(".")[1] for r in rows for k in r
                              if k.startswith("cylinders.") and k.endswith(".supply_energy")))
    results: dict = {}
    for cond in conditions:
        results[cond.name] = {}
        for ctl in controllers:
            r = by.get((ctl.name, cond.name))
            results[cond.name][ctl.name] = _row_metrics(r, joints, cyls, phases) if r else \
                {"status": "missing", "reason": "not run", "joints": {}, "cylinders": {},
                 "totals": {}}
    diverged = [{"controller": c, "condition": k, "status": m["status"], "reason": m["reason"]}
                for k, per in results.items() for c, m in per.items() if m["status"] != "ok"]
    return {"name": study.name, "rig": base.rig, "duration": base.simulation.duration,
            "joints": joints, "cylinders": cyls, "phases": phases,
            "units": {"errors": "rad", "supply_energy": "J", "valve_reversals": "1",
                      "command_travel": "V/s", "valve_saturation_time": "s"},
            "controllers": {c.name: {"description": c.description, "set": c.overrides}
                            for c in controllers},
            "conditions": {c.name: {"description": c.description, "set": c.overrides,
                                    "plant_factors": c.plant} for c in conditions},
            "results": results, "not_ok": diverged}


def _mrad(v) -> str:
    return "-" if v is None else f"{1e3 * v:.3g}"


def _num(v, fmt="{:.3g}") -> str:
    return "-" if v is None else fmt.format(v)


def report_markdown(rep: dict) -> str:
    """compare.md: a summary table, then one table per condition."""
    ctl = list(rep["controllers"])
    cond = list(rep["conditions"])
    joints, phases = rep["joints"], rep["phases"]
    lines = [f"# Comparison {rep['name']}: {len(ctl)} controllers, {len(cond)} conditions",
             "", f"Rig `{rep['rig']}`, {rep['duration']:g} s per run. Errors |q - q_d| in mrad "
             "(the largest over the joints where one number is shown); a dash: not ok.", ""]
    for metric, label, unit, scale in METRICS:
        lines += [f"**{label}** [{unit}]", "", "| controller | " + " | ".join(cond) + " |",
                  "|---|" + "---:|" * len(cond)]
        for c in ctl:
            cells = []
            for k in cond:
                v = _value(rep["results"][k][c], metric)
                cells.append("-" if v is None else (f"{v * scale:.3g}" if metric !=
                                                    "valve_reversals" else f"{v:.0f}"))
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
    for k in cond:
        lines += [f"## {k}: {rep['conditions'][k]['description']}", ""]
        head = ["controller", "status", "RMS", "max"] + [f"RMS {p}" for p in phases] + \
            ["standing hold", "standing rest", "travel V/s", "energy J", "reversals"]
        lines += ["| " + " | ".join(head) + " |", "|---|---|" + "---:|" * (len(head) - 2)]
        for c in ctl:
            m = rep["results"][k][c]

            def per_joint(f, m=m):
                return " / ".join(f(m["joints"][j]) for j in joints if j in m["joints"]) or "-"

            row = [c, m["status"],
                   per_joint(lambda j: _mrad(j["rms_error"])),
                   per_joint(lambda j: _mrad(j["max_abs_error"]))]
            for p in phases:
                row.append(per_joint(lambda j, p=p: _mrad(j["phases"].get(p, {}).get(
                    "rms_error"))))
            for h in ("hold", "rest"):
                row.append(per_joint(lambda j, h=h: _mrad(j["standing_error"].get(h))))
            t = m.get("totals", {})
            row += [_num(t.get("command_travel")), _num(t.get("supply_energy"), "{:.4g}"),
                    _num(t.get("valve_reversals"), "{:.0f}")]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    if rep["not_ok"]:
        lines += ["## Runs that did not end ok", ""]
        for d in rep["not_ok"]:
            lines.append(f"* {d['controller']} / {d['condition']}: {d['status']}: {d['reason']}")
        lines.append("")
    return "\n".join(lines)


def _figure(w: float, h: float, rows: int = 1, cols: int = 1, **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False, **kw)
    return fig, axes


def write_figures(rep: dict, out: Path, run_dirs: dict) -> list[Path]:
    """The error traces side by side (one figure per condition: a panel per controller
    and joint, all panels on one scale) and a bar chart per metric."""
    from .logs import load_run

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    ctl, cond = list(rep["controllers"]), list(rep["conditions"])
    joints = rep["joints"]
    colours = [f"C{i}" for i in range(10)]
    for k in cond:
        traces = {}
        for c in ctl:
            d = run_dirs.get((c, k))
            if d is not None and (d / "run.mcap").is_file():
                log = load_run(d / "run.mcap", topics=["/arm/state"])
                traces[c] = (log.time, log.topics["/arm/state"]["q_error"])
        if not traces:
            continue
        ncol = min(4, len(ctl))
        nrow = -(-len(ctl) // ncol)
        fig, axes = _figure(3.3 * ncol, (2.0 * nrow + 0.2) * len(joints) + 0.7,
                            nrow * len(joints), ncol, sharex=True, sharey="all")
        for ax in axes.flat:
            ax.set_visible(False)
        for ci, c in enumerate(ctl):
            for ji, j in enumerate(joints):
                ax = axes[ji * nrow + ci // ncol, ci % ncol]
                ax.set_visible(True)
                m = rep["results"][k][c]
                rms = m["joints"].get(j, {}).get("rms_error") if m["joints"] else None
                if c in traces:
                    t, e = traces[c]
                    ax.plot(t, 1e3 * e[:, ji], lw=0.7, color=colours[ci % 10])
                else:
                    ax.text(0.5, 0.5, "not run", transform=ax.transAxes, ha="center")
                ax.axhline(0.0, color="0.6", lw=0.5)
                ax.grid(alpha=0.3)
                head = f"{c}: RMS {_mrad(rms)} mrad" + ("" if m["status"] == "ok" else
                                                        f" ({m['status']})")
                ax.set_title(head if len(joints) == 1 else f"{head} ({j})", fontsize=8)
                ax.set_ylabel(f"{j}: q - q_d [mrad]", fontsize=7)
                ax.set_xlabel("t [s]", fontsize=7)
                ax.tick_params(labelsize=7)
        fig.suptitle(f"Tracking error, condition '{k}': {rep['conditions'][k]['description']}"
                     " (one scale for all panels)", fontsize=9)
        fig.tight_layout()
        p = fig_dir / f"traces_{k}.png"
        fig.savefig(p, dpi=110)
        written.append(p)
    for metric, label, unit, scale in METRICS:
        fig, axes = _figure(max(6.0, 1.1 * len(cond) * max(1, len(ctl)) / 3), 3.6)
        ax = axes[0, 0]
        width = 0.8 / max(1, len(ctl))
        xs = np.arange(len(cond))
        for ci, c in enumerate(ctl):
            vals = [_value(rep["results"][k][c], metric) for k in cond]
            h = [np.nan if v is None else v * scale for v in vals]
            ax.bar(xs + (ci - (len(ctl) - 1) / 2) * width, h, width, label=c,
                   color=colours[ci % 10])
            for xi, v in zip(xs, vals, strict=True):
                if v is None:
                    ax.text(xi + (ci - (len(ctl) - 1) / 2) * width, 0.0, "x", ha="center",
                            va="bottom", color="red", fontsize=8)
        ax.set_xticks(xs, cond, fontsize=8)
        ax.set_ylabel(f"{label} [{unit}]", fontsize=8)
        if metric in ("rms_error", "max_abs_error", "standing_error", "valve_reversals"):
            pos = [v for c in ctl for k in cond
                   if (v := _value(rep["results"][k][c], metric)) is not None and v > 0]
            if pos and max(pos) / min(pos) > 30:
                ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_title(f"{label} by condition (x: not ok)", fontsize=9)
        fig.tight_layout()
        p = fig_dir / f"bars_{metric}.png"
        fig.savefig(p, dpi=110)
        written.append(p)
    return written


def run_compare(study: CompareStudy, out: Path, *, backend: str = "local",
                jobs: int | None = None, address: str | None = None, force: bool = False,
                progress: bool = True, figures: bool = True) -> tuple[dict, object]:
    """Run the comparison's samples (those not already in ``out``) and write compare.json,
    compare.md and the figures. Returns (the report, the sweep's result)."""
    res = run_study(study, out, backend=backend, jobs=jobs, address=address, logs="mcap",
                    force=force, progress=progress)
    rows = res.rows
    rep = build_report(study, rows)
    out = Path(out)
    (out / "compare.json").write_text(json.dumps(rep, indent=2) + "\n", encoding="utf-8")
    (out / "compare.md").write_text(report_markdown(rep) + "\n", encoding="utf-8")
    if figures and not res.interrupted:
        run_dirs = {(r["controller"], r["condition"]): out / "runs" / f"{r['sample']:05d}"
                    for r in rows}
        write_figures(rep, out, run_dirs)
    return rep, res


def compare_main(args) -> int:
    """``hydrocascade compare`` (module docstring)."""
    from .cli import _rig_overrides

    over = _rig_overrides(args)
    if args.duration is not None:
        over.append(f"simulation.duration={args.duration!r}")
    ctl = [c.strip() for c in args.controllers.split(",") if c.strip()] if args.controllers \
        else None
    cond = [c.strip() for c in args.conditions.split(",") if c.strip()] if args.conditions \
        else None
    study = load_comparison(args.spec, controllers=ctl, conditions=cond, overrides=over)
    out = Path(args.out) if args.out else Path("runs") / "compare" / study.name
    rep, res = run_compare(study, out, backend=args.backend, jobs=args.jobs,
                           address=args.address, force=args.force, progress=not args.quiet)
    if res.interrupted:
        print(f"interrupted: {len(res.rows)} of {res.total} runs done; the same command "
              f"resumes -> {out}", file=sys.stderr)
        return res.exit_code
    n_bad = len(rep["not_ok"])
    print(f"{study.name}: {len(rep['controllers'])} controllers x {len(rep['conditions'])} "
          f"conditions, {res.total} runs ({res.ran} run now, {res.skipped} already done; "
          f"{n_bad} not ok) -> {out / 'compare.md'}")
    return 0
