"""The results table: one row per sample, its columns, Parquet and CSV in and out.

A row holds where the sample sits in the design (``sample``, ``grid_point``, ``draw``,
``seed``), its parameter values, ``status`` and ``reason``, the run's metrics and event
counts flattened to dotted column names (``joints.shoulder.rms_error``), the per-run
statistics of :mod:`hydrocascade.analysis` (``ffhat.*``, ``residual.*``, ``gains.*``),
``code``, ``config_sha`` and ``wall_time``. ``results.parquet`` carries the study's
description (``study.json``) as its schema metadata ``hydrocascade.sweep``;
``results.csv`` is the same table as text.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..config import Config, ConfigError

__all__ = ["FIXED_COLUMNS", "METRIC_PREFIXES", "flatten", "run_columns", "write_table",
           "read_results"]

#: columns every row has (besides the parameters and the metrics)
FIXED_COLUMNS = ("sample", "grid_point", "draw", "seed", "status", "reason", "config_sha",
                 "wall_time", "code")
#: prefixes of metric columns (a parameter name may not start with one)
METRIC_PREFIXES = ("joints.", "cylinders.", "lyapunov.", "events.", "ffhat.", "gains.",
                   "residual.", "activity.", "samples", "duration", "t_end")


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested dict -> {"a.b.c": scalar}; lists become JSON text."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            out[key] = json.dumps(list(v))
        else:
            out[key] = v
    return out



def run_columns(cfg: Config, res, history: dict | None = None, gain_conditions: bool = True,
                kinematics=None) -> dict:
    """The columns of one run's row: status, reason, t_end, the summary's metrics and
    events, the friction estimate over the holds, the residual set and the valves'
    activity (from ``history``, default the run's own, if kept), and with
    ``gain_conditions`` the gain conditions.

    ``res``: the :class:`hydrocascade.sim.RunResult` of ``cfg``; ``history``: at least
    :data:`hydrocascade.analysis.RUN_STATS_FIELDS`; ``kinematics``: a function giving
    :func:`hydrocascade.gains.reference_motion` of a configuration (default that function
    itself; a worker passes one that remembers them).
    """
    from ..analysis import activity_stats, gain_stats, hold_friction_stats, residual_stats
    from ..gains import evaluate, reference_motion
    from ..runner import summary_dict
    from ..trajectory import phases as task_phases

    summary = summary_dict(cfg, res)
    row: dict = {"status": res.status, "reason": res.reason, "t_end": res.t_end}
    row.update(flatten(summary["metrics"]))
    row.update(flatten(summary["events"], "events."))
    history = res.history if history is None else history
    if history is not None:
        row.update(hold_friction_stats(history, task_phases(cfg), res.cylinder_names,
                                       res.t_end))
        row.update(residual_stats(history, res.joint_names, res.cylinder_names))
        row.update(activity_stats(history, cfg, res.cylinder_names))
    if gain_conditions and cfg.controller.kind == "cascade":
        try:
            conds = evaluate(cfg, motion=(kinematics or reference_motion)(cfg))
        except (ArithmeticError, ValueError) as e:
            row["gains.error"] = f"{type(e).__name__}: {e}"
        else:
            row.update(gain_stats(conds))
    return row


def _columns(rows: list[dict], param_names: list[str]) -> list[str]:
    seen: dict[str, None] = {}
    for c in ("sample", "grid_point", "draw", "seed", *param_names, "status", "reason"):
        seen[c] = None
    for r in rows:
        for c in r:
            seen.setdefault(c, None)
    cols = [c for c in seen if c not in ("config_sha", "wall_time")]
    return cols + ["config_sha", "wall_time"]


def write_table(rows: list[dict], out: Path, param_names: list[str],
                metadata: dict | None = None) -> list[Path]:
    """``results.parquet`` (pyarrow) and ``results.csv``; rows sorted by sample index."""
    import csv

    rows = sorted(rows, key=lambda r: r["sample"])
    cols = _columns(rows, param_names)
    written = []
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - pyarrow is in the ray/sweep extras
        pa = None
        print("warning: pyarrow is not installed: results.csv only (pip install "
              "'hydrocascade[sweep]')", file=sys.stderr)
    if pa is not None:
        arrays = []
        for c in cols:
            vals = [r.get(c) for r in rows]
            try:
                arr = pa.array(vals)
            except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError):
                arr = pa.array([None if v is None else str(v) for v in vals], pa.string())
            if pa.types.is_null(arr.type):
                arr = pa.array(vals, pa.float64())
            arrays.append(arr)
        meta = {b"hydrocascade.sweep": json.dumps(metadata or {}).encode()}
        table = pa.Table.from_arrays(arrays, names=cols).replace_schema_metadata(meta)
        tmp = out / ".results.parquet.tmp"
        pq.write_table(table, tmp)
        tmp.replace(out / "results.parquet")
        written.append(out / "results.parquet")
    tmp = out / ".results.csv.tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow(["" if r.get(c) is None else
                        (repr(r[c]) if isinstance(r[c], float) else r[c]) for c in cols])
    tmp.replace(out / "results.csv")
    written.append(out / "results.csv")
    return written


def read_results(path: str | Path) -> tuple[dict[str, list], dict]:
    """Columns of a results table (parquet, csv or a sweep directory) and its metadata."""
    p = Path(path)
    if p.is_dir():
        if (p / "results.parquet").is_file():
            p = p / "results.parquet"
        elif (p / "results.csv").is_file():
            p = p / "results.csv"
        else:
            raise ConfigError(f"{path}: a directory without results.parquet or results.csv")
    if not p.is_file():
        raise ConfigError(f"{p}: no such results table")
    meta: dict = {}
    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        try:
            t = pq.read_table(p)
        except Exception as e:  # noqa: BLE001 - not a parquet file
            raise ConfigError(f"{p}: not a readable Parquet table ({e})") from None
        md = t.schema.metadata or {}
        if b"hydrocascade.sweep" in md:
            meta = json.loads(md[b"hydrocascade.sweep"])
        return {c: t.column(c).to_pylist() for c in t.column_names}, meta
    import csv

    with open(p, newline="", encoding="utf-8") as f:
        rd = csv.reader(f)
        try:
            header = next(rd)
        except StopIteration:
            raise ConfigError(f"{p}: an empty CSV file") from None
        cols: dict[str, list] = {h: [] for h in header}
        for line in rd:
            for h, v in zip(header, line, strict=False):
                cols[h].append(_csv_value(v))
    sj = p.parent / "study.json"
    if sj.is_file():
        meta = json.loads(sj.read_text())
    return cols, meta


def _csv_value(v: str):
    if v == "":
        return None
    if v in ("True", "False"):
        return v == "True"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v

