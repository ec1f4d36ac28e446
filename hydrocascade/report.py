"""``hydrocascade analyze``: run metrics from MCAP logs alone, side by side.

No simulation runs here. Each log is read with :func:`hydrocascade.logs.load_run`,
cut back into :class:`~hydrocascade.recorders.base.LogBlock` s and fed to the same
:class:`~hydrocascade.analysis.MetricsAccumulator` the simulation uses for
``summary.json``, with the phases of the trajectory rebuilt from the run's own
configuration (the ``config_toml`` metadata). The metrics of a log therefore equal
the run's in-memory metrics (``RunResult.metrics``, ``summary.json``).

Library use::

    from hydrocascade.report import load_log, log_metrics, format_table

    run = load_log("runs/paper-.../with_compensation")     # a run.mcap or its directory
    m = log_metrics(run)                                    # the summary.json metrics
    print(m["joints"]["shoulder"]["phases"]["hold"]["rms_error"])
    print(format_table({"a": analyze_log(run)}))

Errors in the input (a missing path, a file that is not an MCAP log, an MCAP that
is not a hydrocascade run) raise :class:`hydrocascade.config.ConfigError`, which
the command line turns into exit status 2 before anything is written.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from .analysis import MetricsAccumulator
from .config import Config, ConfigError, load_config_text
from .logs import RunLog, load_run
from .recorders.base import LogBlock
from .runner import json_safe
from .trajectory import phases

__all__ = ["resolve_mcap", "load_log", "run_config", "run_phases", "log_blocks", "log_metrics",
           "analyze_log", "analyze_paths", "format_table", "run_labels", "analyze_main",
           "joint_error", "BLOCK_ROWS"]

#: rows per block fed to the accumulator: it sums row by row
#: (:func:`hydrocascade.analysis.accumulate_block`), so the metrics of a log equal the
#: run's in-memory ones bit for bit whatever the size; this one only bounds the Python per
#: block and the views per call
BLOCK_ROWS = 1000


# the fields the metrics read (a log without them is not a usable run log)
_NEEDED = {
    "/arm/state": ("q_error",),
    "/cylinder/state": ("p_a", "p_b", "valve_command", "opening", "f_friction"),
    "/controller/state": ("f_friction_estimate", "lyapunov_V"),
}


# ------------------------------------------------------------------------ reading
def resolve_mcap(path: str | Path) -> Path:
    """``path`` itself, or ``path/run.mcap`` for a run directory; ConfigError if absent."""
    p = Path(path)
    if p.is_dir():
        if not (p / "run.mcap").is_file():
            raise ConfigError(f"{p}: a directory without run.mcap (expected a run directory "
                              "or an MCAP file)")
        return p / "run.mcap"
    if not p.exists():
        raise ConfigError(f"{p}: no such file or directory (expected a run.mcap or a run "
                          "directory)")
    if not p.is_file():
        raise ConfigError(f"{p}: not a regular file")
    return p


def load_log(path: str | Path) -> RunLog:
    """Read one run log; ConfigError for anything that is not a hydrocascade MCAP log."""
    p = resolve_mcap(path)
    try:
        run = load_run(p)
    except ValueError as e:  # the sentence names the file and what is wrong with it
        raise ConfigError(str(e)) from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the file ({e.strerror or e})") from None
    if "config_toml" not in run.metadata:
        if not run.complete and not _has_closing_magic(p):
            raise ConfigError(f"{p} is an MCAP log cut short after {p.stat().st_size} bytes "
                              "(its writer was stopped) before the run's configuration was "
                              "recorded: there is nothing to analyze")
        raise ConfigError(f"{p} is an MCAP file, but not a hydrocascade run log (it has no "
                          "'hydrocascade' metadata record with the run's configuration)")
    for topic, names in _NEEDED.items():
        have = run.topics.get(topic)
        if have is None:
            raise ConfigError(f"{p}: the log has no {topic} channel (has "
                              f"{', '.join(sorted(run.topics)) or 'none'})")
        missing = [n for n in names if n not in have]
        if missing:
            raise ConfigError(f"{p}: {topic} lacks the field(s) {', '.join(missing)}")
    if len(run) == 0:
        raise ConfigError(f"{p}: the log holds no samples")
    return run


def _has_closing_magic(p: Path) -> bool:
    """Whether the file ends as every finished MCAP file does."""
    magic = b"\x89MCAP0\r\n"
    try:
        with open(p, "rb") as f:
            f.seek(0, 2)
            if f.tell() < len(magic):
                return False
            f.seek(-len(magic), 2)
            return f.read() == magic
    except OSError:
        return False


def run_config(run: RunLog) -> Config:
    """The run's fully resolved configuration, from its ``config_toml`` metadata."""
    try:
        return load_config_text(run.metadata["config_toml"], source=f"{run.path} (config_toml)")
    except ConfigError as e:
        raise ConfigError(f"{run.path}: the configuration stored in the log is unusable: {e}") \
            from None


def run_phases(cfg: Config) -> list[tuple[str, float, float]]:
    """The phases (motion, hold, return, rest) of the run's trajectory, as the simulation."""
    return phases(cfg)


def log_blocks(run: RunLog, rows: int = BLOCK_ROWS) -> Iterator[LogBlock]:
    """The log as consecutive LogBlocks of ``rows`` rows (views, no copies)."""
    n = len(run)
    for a in range(0, n, rows):
        b = min(a + rows, n)
        yield LogBlock(time_ns=run.time_ns[a:b],
                       topics={t: {f: arr[a:b] for f, arr in fields.items()}
                               for t, fields in run.topics.items()})


def log_metrics(run: RunLog, cfg: Config | None = None) -> dict:
    """The metrics of ``summary.json`` (MetricsAccumulator), computed from the log alone."""
    cfg = run_config(run) if cfg is None else cfg
    acc = MetricsAccumulator(run_phases(cfg), run.joint_names, run.cylinder_names,
                             cfg.valve.command_limit)
    for block in log_blocks(run):
        acc.update(block)
    return acc.result()


def analyze_log(run: RunLog) -> dict:
    """Status, what the run was, its metrics and, for a run whose controller logs the
    stability monitor (the cascade), its :func:`hydrocascade.stability.stability_report`
    (JSON-ready, SI units)."""
    from .stability import has_monitor, stability_report

    cfg = run_config(run)
    status = run.status if run.complete else "incomplete"
    stability = (stability_report(run.time, run.topics, run.cylinder_names, cfg)
                 if has_monitor(run.topics) and len(run) > 0 else None)
    return {
        "path": str(run.path),
        "status": status,
        "reason": run.reason if run.complete else
        "the log was not closed (writer killed); metrics cover the recovered samples",
        "scenario": run.metadata.get("scenario", cfg.scenario),
        "friction_compensation": bool(cfg.controller.friction_compensation),
        "controller": cfg.controller.kind,
        "joint_names": list(run.joint_names),
        "cylinder_names": list(run.cylinder_names),
        "metrics": log_metrics(run, cfg),
        "stability": stability,
    }


def analyze_paths(paths: Sequence[str | Path]) -> tuple[dict[str, dict], dict[str, RunLog]]:
    """Every path read and analysed (all are read before any result is used)."""
    if not paths:
        raise ConfigError("analyze: no run given (pass run.mcap files or run directories)")
    runs: dict[str, RunLog] = {}
    for p in paths:
        key = str(p)
        if key in runs:
            continue
        runs[key] = load_log(p)
    return {k: analyze_log(r) for k, r in runs.items()}, runs


# ------------------------------------------------------------------------ the table
def run_labels(paths: Sequence[str]) -> list[str]:
    """Short column labels: the run directory's name (or the file stem), unique."""
    def short(p: str, depth: int) -> str:
        q = Path(p)
        parts = (q.parent.parts if q.name == "run.mcap" else q.with_suffix("").parts)
        return "/".join(parts[-depth:]) if parts else q.name

    for depth in (1, 2, 3):
        labels = [short(p, depth) for p in paths]
        if len(set(labels)) == len(labels):
            return labels
    return [str(p) for p in paths]


def _num(x, scale: float = 1.0, fmt: str = ".4g") -> str:
    if x is None:
        return "-"
    x = float(x)
    if not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return format(x * scale, fmt)


def _rows(results: list[dict]) -> list[tuple[str, list[str]] | str]:
    """Table rows: (label, one cell per run) or a section heading string."""
    rows: list[tuple[str, list[str]] | str] = []
    R = results

    def row(label, get, scale=1.0, fmt=".4g"):
        cells = []
        for r in R:
            try:
                cells.append(_num(get(r), scale, fmt))
            except (KeyError, TypeError):
                cells.append("-")
        rows.append((label, cells))

    rows.append(("status", [r["status"] for r in R]))
    rows.append(("scenario", [str(r["scenario"]) for r in R]))
    rows.append(("friction compensation",
                 ["on" if r["friction_compensation"] else "off" for r in R]))
    row("duration [s]", lambda r: r["metrics"]["duration"], fmt=".3f")
    row("samples", lambda r: r["metrics"]["samples"], fmt=".0f")
    joints = list(dict.fromkeys(j for r in R for j in r["joint_names"]))
    cyls = list(dict.fromkeys(c for r in R for c in r["cylinder_names"]))
    phases = ("motion", "hold", "return", "rest")
    for j in joints:
        rows.append(f"joint {j}: tracking error q - q_d [rad]")
        e = ".3e"
        row("  RMS |e|, whole run", lambda r, j=j: r["metrics"]["joints"][j]["rms_error"], fmt=e)
        row("  max |e|, whole run", lambda r, j=j: r["metrics"]["joints"][j]["max_abs_error"],
            fmt=e)
        for ph in phases:
            row(f"  RMS |e|, {ph}",
                lambda r, j=j, ph=ph: r["metrics"]["joints"][j]["phases"][ph]["rms_error"], fmt=e)
            row(f"  max |e|, {ph}",
                lambda r, j=j, ph=ph: r["metrics"]["joints"][j]["phases"][ph]["max_abs_error"],
                fmt=e)
        for ph in ("hold", "rest"):
            row(f"  steady-state e, {ph} (mean, last 1 s)",
                lambda r, j=j, ph=ph: r["metrics"]["joints"][j]["steady_state_error"][ph],
                fmt="+.3e")
    for c in cyls:
        rows.append(f"cylinder {c}")
        def cm(key, c=c):
            return lambda r: r["metrics"]["cylinders"][c][key]
        row("  peak p_a [bar]", cm("p_a_max"), 1e-5, ".3f")
        row("  peak p_b [bar]", cm("p_b_max"), 1e-5, ".3f")
        row("  lowest p_a [bar]", cm("p_a_min"), 1e-5, ".3f")
        row("  lowest p_b [bar]", cm("p_b_min"), 1e-5, ".3f")
        row("  valve saturated [s]", cm("valve_saturation_time"), fmt=".3f")
        row("  in the dead zone [s]", cm("deadzone_dwell_time"), fmt=".3f")
        row("  friction estimate error RMS [N]", cm("friction_estimate_rms_error"))
        row("  friction estimate error max [N]", cm("friction_estimate_max_error"))
    rows.append("Lyapunov function V (Eq. A11)")
    row("  max", lambda r: r["metrics"]["lyapunov"]["max"])
    row("  final", lambda r: r["metrics"]["lyapunov"]["final"])
    row("  mean over the last 1 s", lambda r: r["metrics"]["lyapunov"]["final_second_mean"])
    if any(r.get("stability") for r in R):
        _stability_rows(R, row, rows)
    return rows


def _stability_rows(R, row, rows) -> None:
    """The stability monitor's rows (hydrocascade.stability.stability_report), per phase."""
    from .stability import CAUSES

    phases = list(dict.fromkeys(p for r in R if r.get("stability")
                                for p in r["stability"]["phases"]))

    def st(ph, *keys):
        def get(r):
            v = r["stability"]["phases"][ph]
            for k in keys:
                v = v[k]
            return v
        return get

    for ph in phases:
        rows.append(f"stability monitor (appendix A), {ph}")
        row("  max |e| [rad]", st(ph, "max_abs_error"), fmt=".3e")
        row("  residual set D-bar/alpha, smallest [rad]", st(ph, "bound_min"), fmt=".3e")
        row("  alpha = 0 (no finite set) [%]", st(ph, "alpha_zero_fraction"), 100, ".1f")
        row("  alpha, largest [SI]", st(ph, "alpha_max"), fmt=".4g")
        row("  D-bar, largest [SI]", st(ph, "D_bar_max"), fmt=".4g")
        row("  error inside the set [%]", st(ph, "inside_fraction"), 100, ".1f")
        row("  V rose [%]", st(ph, "V_rose_fraction"), 100, ".1f")
        row("  V rose where Eq. A25 forbids it [%]", st(ph, "forbidden_rise_fraction"), 100,
            ".1f")
        row("  the proof's claims failed (that, or outside the set) [%]",
            st(ph, "failure_fraction"), 100, ".1f")
        for c in CAUSES:
            row(f"    of those: {c.replace('_', ' ')} [%]", st(ph, "causes", c), 100, ".1f")
        for part in ("mechanical", "observer", "force"):
            row(f"  peak V_{part} [J]", st(ph, "peaks", f"V_{part}"), fmt=".4g")
        for part in ("mechanical", "observer", "force"):
            row(f"  peak V_{part}, scaled [1]", st(ph, "peaks", f"V_{part}_scaled"), fmt=".4g")


def format_table(results: dict[str, dict]) -> str:
    """The runs' metrics side by side, one aligned column per run, with a legend."""
    paths = list(results)
    labels = run_labels(paths)
    rows = _rows([results[p] for p in paths])
    lw = max(len(r[0]) for r in rows if isinstance(r, tuple))
    lw = max(lw, max((len(r) for r in rows if isinstance(r, str)), default=0) - 4)
    cw = [max(12, len(lab), *(len(r[1][i]) for r in rows if isinstance(r, tuple)))
          for i, lab in enumerate(labels)]
    pairs = list(zip(labels, paths, strict=True))
    out = [f"[{i + 1}] {lab}: {p}" for i, (lab, p) in enumerate(pairs)]
    out.append("")
    head = " " * lw + "".join(f"  {lab:>{w}}" for lab, w in zip(labels, cw, strict=True))
    out.append(head)
    out.append("-" * len(head))
    for r in rows:
        if isinstance(r, str):
            out.append(r)
        else:
            cells = "".join(f"  {c:>{w}}" for c, w in zip(r[1], cw, strict=True))
            out.append(f"{r[0]:<{lw}}{cells}")
    reasons = [(lab, results[p]["reason"]) for lab, p in pairs if results[p].get("reason")]
    if reasons:
        out.append("")
        out += [f"{lab}: {why}" for lab, why in reasons]
    verdicts = [(lab, results[p]["stability"]) for lab, p in pairs
                if results[p].get("stability")]
    if verdicts:
        from .stability import format_report

        out.append("")
        out.append("stability monitor (docs/stability.md): the residual set of Eq. A26 and "
                   "the assumptions of the proof, per phase")
        for lab, rep_ in verdicts:
            out += [f"{lab}: {line}" for line in format_report(rep_).splitlines()]
    return "\n".join(out)


def _plots_dir(plots: str | Path) -> Path:
    d = Path(plots)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"--plots {d}: exists and is not a directory")
    parent = d if d.exists() else next((p for p in d.parents if p.exists()), Path("."))
    import os

    if not os.access(parent, os.W_OK):
        raise ConfigError(f"--plots {d}: {parent} is not writable")
    return d


def analyze_main(paths: Sequence[str], as_json: bool = False,
                 plots: str | Path | None = None) -> int:
    """The ``hydrocascade analyze`` command; returns the exit status (0)."""
    plot_dir = _plots_dir(plots) if plots else None  # checked before anything is read
    results, runs = analyze_paths(paths)
    if as_json:
        print(json.dumps(json_safe(results), indent=2))
    else:
        print(format_table(results))
    if plot_dir is not None:
        from .figures import analysis_figures

        labels = run_labels(list(results))
        written = analysis_figures(list(zip(labels, runs.values(), strict=True)), plot_dir,
                                   [run_config(r) for r in runs.values()])
        print(f"wrote {len(written)} figures to {plot_dir}: "
              + ", ".join(p.name for p in written), file=sys.stderr if as_json else sys.stdout)
    return 0


# ------------------------------------------------------------------ small helpers
def joint_error(run: RunLog, joint: int = 0) -> np.ndarray:
    """q - q_d of one joint (rad), shape (k,)."""
    return run.topics["/arm/state"]["q_error"][:, joint]
