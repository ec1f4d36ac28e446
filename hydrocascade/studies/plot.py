"""Figures from a sweep's results table (``hydrocascade sweep-plot``, ``[[plot]]`` tables).

* a metric against one parameter (``x``): every sample as a point, and where x takes
  few values the median per x as a line (min-max band), one colour per value of ``by``;
* a metric over two parameters (``x``, ``y``): a heat map of the mean per cell when the
  samples form a grid (one panel per value of ``by``), a coloured scatter otherwise;
* the gain map (``kind = "gain_map"``): the metric over (K_obs, K_D), with the regions
  where the paper's Eq. 19 (K_obs < 2 sigma0/(sigma1 |J|)) and Eq. 20 (K_D > 1/2
  (|J| A_max - J^2 K_obs) sigma1) hold drawn on top. The boundaries come from
  :func:`hydrocascade.gains.evaluate` on the study's base configuration over a dense
  K_obs axis; samples that diverged or failed are crosses, samples where the exact
  N_2 block condition fails are marked with a black square.

Samples whose status is not "ok" are drawn as red crosses at their metric value (or at
the bottom of the axis when it has none).
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path

import numpy as np

from ..config import Config, ConfigError
from .results import read_results

__all__ = ["plot_metric", "plot_gain_map", "plot_from_spec", "sweep_plot_main",
           "default_metric", "metric_figure", "gain_map_figure", "axis_label",
           "metric_label", "metric_unit"]

#: the Eq. 20 boundary: white on the map (which is dark and bright in places), with a
#: dark outline so that it reads on the yellow end of the colour map and in the legend
EQ20_COLOR, EQ20_OUTLINE = "white", "0.15"


def _figure(w: float, h: float, **kw):
    """A matplotlib Figure on the Agg canvas (no pyplot: nothing global is touched)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), **kw)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out: Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    return out


# ---------------------------------------------------------------- names and units
@functools.lru_cache(maxsize=1)
def _config_meta() -> dict[str, tuple[str, str]]:
    """Every dotted configuration key -> (unit, meaning), from :func:`config.describe`."""
    from ..config import describe

    return {k: (unit, doc) for k, unit, _allowed, doc in describe()}


def _short_key(key: str) -> str:
    """The shortest dotted tail of ``key`` that no other configuration key ends with."""
    parts = key.split(".")
    keys = _config_meta()
    for n in range(1, len(parts) + 1):
        tail = ".".join(parts[-n:])
        if sum(1 for k in keys if k == tail or k.endswith("." + tail)) <= 1:
            return tail
    return key


def _unit_text(unit: str) -> str:
    return "[-]" if unit in ("", "-", "1") else f"[{unit}]"


def _parameter(meta: dict, name: str) -> dict | None:
    for p in (meta or {}).get("parameters", []):
        if p.get("name") == name:
            return p
    return None


def _compress(keys: list[str]) -> str:
    """friction.plus.F_c ... friction.minus.sigma2 -> friction.{plus,minus}.{F_c,F_s,sigma2}."""
    split = [k.split(".") for k in keys]
    if len(keys) > 1 and len({len(s) for s in split}) == 1:
        cols = [list(dict.fromkeys(s[i] for s in split)) for i in range(len(split[0]))]
        if math.prod(len(c) for c in cols) == len(set(keys)):
            return ".".join(c[0] if len(c) == 1 else "{" + ",".join(c) + "}" for c in cols)
    return ", ".join(keys)


_TARGET = {"plant": "the plant's", "controller": "the controller's believed"}
_RATIO = {"plant": "plant / controller's model", "controller": "controller's model / plant",
          "both": "x the base value"}


def axis_label(name: str, meta: dict | None = None) -> str:
    """An axis label for a column: its name, meaning and unit.

    Parameters take both from the configuration's metadata (:func:`config.describe`):
    ``controller.gains.K_D`` -> ``K_D: s0 gain of Eq. 14 [N m s/rad]``; a relative
    parameter is a factor (``payload_factor [-]: plant / controller's model of
    arm.link2.mass (mass (with payload))``). Metric columns get their unit from the
    logged field they summarise (:func:`metric_label`).
    """
    info = _config_meta()
    p = _parameter(meta or {}, name)
    keys = list(p.get("keys", ())) if p else ([name] if name in info else [])
    if not keys or any(k not in info for k in keys):
        return metric_label(name)
    target = p.get("target", "both") if p else "both"
    if p and p.get("relative"):
        what = _compress(keys)
        if len(keys) == 1:
            what += f" ({info[keys[0]][1]})"
        return f"{name} [-]: {_RATIO.get(target, target)} of {what}"
    units = list(dict.fromkeys(info[k][0] for k in keys))
    unit = _unit_text(units[0]) if len(units) == 1 else "[" + ", ".join(units) + "]"
    owner = f"{_TARGET[target]} " if target in _TARGET else ""
    if len(keys) == 1 and name == keys[0]:
        return f"{owner}{_short_key(name)}: {info[name][1]} {unit}"
    if len(keys) == 1:
        return f"{name}: {owner}{keys[0]} ({info[keys[0]][1]}) {unit}"
    return f"{name}: {owner}{_compress(keys)} {unit}"


def _wrap(text: str, inches: float) -> str:
    """Break a label into lines that fit ``inches`` of axis (at the default font size)."""
    import textwrap

    return textwrap.fill(text, width=max(30, int(11 * inches)), break_on_hyphens=False)


def _group_name(name: str, meta: dict | None) -> str:
    """A short name for legends and panel titles (``friction_compensation = True``)."""
    p = _parameter(meta or {}, name)
    if (p is None or p.get("keys") == [name]) and name in _config_meta():
        return _short_key(name)
    return name


def _field_unit(topic: str, name: str) -> str:
    from ..recorders.base import TOPICS

    return TOPICS[topic][name].split(";", 1)[0].strip()


#: metric column (regular expression) -> (what it summarises: a logged field, topic and
#: name, or a configuration key, and a suffix to its unit); the units themselves are
#: the log schema's and the configuration's
_METRIC_SOURCES: tuple[tuple[str, tuple[str, str], str], ...] = (
    (r"(joints|residual)\..*(rms_error|max_abs_error|steady_state_error\..*)",
     ("/arm/state", "q_error"), ""),
    (r"residual\..*valve_command_std", ("/cylinder/state", "valve_command"), ""),
    (r"cylinders\..*\.p_[ab]_(max|min)", ("/cylinder/state", "p_a"), ""),
    (r"cylinders\..*friction_estimate_(rms|max)_error",
     ("/controller/state", "f_friction_estimate"), ""),
    (r"cylinders\..*_time|duration|t_end", ("config", "simulation.duration"), ""),
    (r"lyapunov\..*", ("/controller/state", "lyapunov_V"), ""),
    (r"ffhat\..*\.slope", ("/controller/state", "f_friction_estimate"), "/s"),
    (r"ffhat\..*", ("/controller/state", "f_friction_estimate"), ""),
    (r"gains\.eq19\.bound", ("config", "controller.gains.K_obs"), ""),
    (r"gains\.eq20\.bound", ("config", "controller.gains.K_D"), ""),
    (r"events\.end_stop_max_speed", ("/cylinder/state", "ydot"), ""),
)


def metric_unit(column: str) -> str | None:
    """The unit of a metric column (None: not known, e.g. counts and flags)."""
    for pattern, (where, name), suffix in _METRIC_SOURCES:
        if re.fullmatch(pattern, column):
            unit = _config_meta()[name][0] if where == "config" else _field_unit(where, name)
            return unit + suffix
    return None


def metric_label(column: str) -> str:
    """``residual.max_abs_error [rad]``: the column (what --metric takes) and its unit."""
    unit = metric_unit(column)
    return column if unit is None else f"{column} {_unit_text(unit)}"


def default_metric(cols: dict) -> str:
    for pat in (r"joints\.[^.]+\.phases\.rest\.rms_error", r"joints\.[^.]+\.rms_error"):
        for c in cols:
            if re.fullmatch(pat, c):
                return c
    raise ConfigError("the table has no joints.<name>.rms_error column: give --metric")


def _column(cols: dict, name: str, what: str) -> list:
    if name not in cols:
        import difflib

        guess = difflib.get_close_matches(name, list(cols), n=1, cutoff=0.5)
        hint = f"; did you mean '{guess[0]}'?" if guess else ""
        raise ConfigError(f"{what} {name!r}: no such column in the results{hint}")
    return cols[name]


def _param_by_key(meta: dict, key: str) -> str | None:
    for p in meta.get("parameters", []):
        if key in p.get("keys", ()) and p.get("target", "both") == "both":
            return p["name"]
    return None


def _floats(vals) -> np.ndarray:
    out = np.full(len(vals), np.nan)
    for i, v in enumerate(vals):
        if isinstance(v, bool):
            out[i] = float(v)
        elif isinstance(v, (int, float)) and v is not None:
            out[i] = float(v)
    return out


def _filter(cols: dict, where: dict | None) -> np.ndarray:
    n = len(cols["sample"])
    keep = np.ones(n, dtype=bool)
    for k, v in (where or {}).items():
        col = _column(cols, k, "where")
        keep &= np.array([_same(a, v) for a in col], dtype=bool)
    return keep


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and \
            not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0)
    return a == b


def _label(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _groups(cols: dict, by: str | None, keep: np.ndarray,
            meta: dict | None = None) -> list[tuple[str, np.ndarray]]:
    if by is None:
        return [("", keep)]
    col = _column(cols, by, "by")
    values = []
    for i, v in enumerate(col):
        if keep[i] and not any(_same(v, u) for u in values):
            values.append(v)
    name = _group_name(by, meta)
    return [(f"{name} = {_label(v)}", keep & np.array([_same(a, v) for a in col]))
            for v in values]


def _log_ok(a: np.ndarray) -> bool:
    a = a[np.isfinite(a)]
    return a.size > 0 and bool(np.all(a > 0)) and a.max() / a.min() > 50


def plot_metric(cols: dict, out: str | Path, *, x: str, metric: str | None = None,
                y: str | None = None, by: str | None = None, where: dict | None = None,
                logx: bool | None = None, logy: bool | None = None, logc: bool | None = None,
                title: str | None = None, meta: dict | None = None) -> Path:
    """A metric against ``x`` (or over ``x`` and ``y``); one PNG at ``out``.

    ``meta``: the table's metadata (its parameters), for the axis labels.
    """
    fig = metric_figure(cols, x=x, metric=metric, y=y, by=by, where=where, logx=logx,
                        logy=logy, logc=logc, title=title, meta=meta)
    return _save(fig, out)


def metric_figure(cols: dict, *, x: str, metric: str | None = None, y: str | None = None,
                  by: str | None = None, where: dict | None = None,
                  logx: bool | None = None, logy: bool | None = None,
                  logc: bool | None = None, title: str | None = None,
                  meta: dict | None = None):
    """The Figure of :func:`plot_metric`."""
    metric = metric or default_metric(cols)
    m = _floats(_column(cols, metric, "metric"))
    xv = _floats(_column(cols, x, "x"))
    status = np.array([s == "ok" for s in cols["status"]])
    keep = _filter(cols, where)
    groups = _groups(cols, by, keep, meta)
    x_label, m_label = axis_label(x, meta), metric_label(metric)
    y_label = axis_label(y, meta) if y is not None else m_label
    if logx is None:
        logx = _log_ok(xv[keep])
    if y is None:
        fig = _figure(7.5, 4.6, layout="tight")
        ax = fig.subplots()
        if logy is None:
            logy = _log_ok(m[keep & status])
        for gi, (label, sel) in enumerate(groups):
            color = f"C{gi}"
            good = sel & status & np.isfinite(m)
            ax.scatter(xv[good], m[good], s=14, alpha=0.45, color=color,
                       label=label if label else None, edgecolors="none")
            ux = np.unique(xv[good])
            if 1 < ux.size <= 30 and ux.size < good.sum():
                mean = np.array([np.median(m[good & (xv == u)]) for u in ux])
                lo = np.array([np.min(m[good & (xv == u)]) for u in ux])
                hi = np.array([np.max(m[good & (xv == u)]) for u in ux])
                ax.plot(ux, mean, "-", color=color, lw=1.6)
                ax.fill_between(ux, lo, hi, color=color, alpha=0.12, lw=0)
            elif 1 < ux.size == good.sum():
                order = np.argsort(xv[good])
                ax.plot(xv[good][order], m[good][order], "-", color=color, lw=1.2)
            bad = sel & ~status
            if np.any(bad):
                yb = np.where(np.isfinite(m[bad]), m[bad], np.nanmin(m[keep]) if
                              np.any(np.isfinite(m[keep])) else 0.0)
                ax.scatter(xv[bad], yb, marker="x", color="red", s=30,
                           label="not ok" if gi == 0 else None)
        ax.set_xlabel(_wrap(x_label, 6.5))
        ax.set_ylabel(_wrap(m_label, 3.8))
        if logx:
            ax.set_xscale("log")
        if logy:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3, which="both")
        if by or np.any(keep & ~status):
            ax.legend(fontsize=8)
    else:
        yv = _floats(_column(cols, y, "y"))
        if logy is None:
            logy = _log_ok(yv[keep])
        if logc is None:
            logc = _log_ok(m[keep & status])
        n = len(groups)
        fig = _figure(5.2 * n + 1.0, 4.4, layout="constrained")
        axes = fig.subplots(1, n, squeeze=False)
        finite = m[keep & status & np.isfinite(m)]
        vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0, 1)
        norm = _norm(logc, vmin, vmax)
        im = None
        for ax, (label, sel) in zip(axes[0], groups, strict=True):
            im = _heat(ax, xv, yv, m, sel, status, norm, logx, logy)
            ax.set_xlabel(_wrap(x_label, 4.6))
            ax.set_ylabel(_wrap(y_label, 3.6))
            ax.set_title(label, fontsize=9)
        if im is not None:
            fig.colorbar(im, ax=list(axes[0]), label=_wrap(m_label, 3.6), shrink=0.9)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _norm(log: bool, vmin: float, vmax: float):
    from matplotlib.colors import LogNorm, Normalize

    if vmin == vmax:
        vmax = vmin + (abs(vmin) or 1.0) * 1e-6
    return LogNorm(vmin, vmax) if log and vmin > 0 else Normalize(vmin, vmax)


def _edges(u: np.ndarray, log: bool) -> np.ndarray:
    v = np.log10(u) if log else u
    if v.size == 1:
        e = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        mid = 0.5 * (v[1:] + v[:-1])
        e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return 10.0 ** e if log else e


def _heat(ax, xv, yv, m, sel, status, norm, logx, logy):
    """Mean metric per (x, y) cell (a grid), or a coloured scatter; crosses for not ok."""
    good = sel & status & np.isfinite(m)
    ux, uy = np.unique(xv[sel]), np.unique(yv[sel])
    im = None
    if ux.size * uy.size <= 4 * max(1, sel.sum()) and ux.size > 1 and uy.size > 1:
        grid = np.full((uy.size, ux.size), np.nan)
        for i, a in enumerate(ux):
            for j, b in enumerate(uy):
                c = good & (xv == a) & (yv == b)
                if np.any(c):
                    grid[j, i] = np.mean(m[c])
        im = ax.pcolormesh(_edges(ux, logx), _edges(uy, logy), np.ma.masked_invalid(grid),
                           norm=norm, cmap="viridis", shading="flat")
    else:
        im = ax.scatter(xv[good], yv[good], c=m[good], norm=norm, cmap="viridis", s=25)
    bad = sel & ~status
    if np.any(bad):
        ax.scatter(xv[bad], yv[bad], marker="x", color="red", s=40, label="not ok")
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    return im


def eq_boundaries(base: Config, k_obs: np.ndarray) -> tuple[float, np.ndarray]:
    """Eq. 19's bound on K_obs and Eq. 20's bound on K_D at each K_obs (base config).

    Eq. 19 holds for K_obs < bound19 (the smallest over cylinders and directions); Eq. 20
    for K_D > bound20(K_obs) (the largest). Both by :func:`hydrocascade.gains.evaluate`.
    """
    import dataclasses

    from ..config import to_toml
    from ..gains import evaluate, reference_motion

    key = (to_toml(base), tuple(float(k) for k in k_obs))
    if key in _BOUNDS:
        b19, b20 = _BOUNDS[key]
        return b19, b20.copy()
    b19 = math.inf
    b20 = np.full(k_obs.size, -math.inf)
    kin = reference_motion(base)  # K_obs does not move the reference
    for i, k in enumerate(k_obs):
        g = dataclasses.replace(base.controller.gains, K_obs=float(k))
        cfg = dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                         gains=g))
        for c in evaluate(cfg, motion=kin):
            if c.name == "Eq. 19":
                b19 = min(b19, c.bound)
            elif c.name == "Eq. 20":
                b20[i] = max(b20[i], c.bound)
    _BOUNDS[key] = (b19, b20.copy())
    return b19, b20


_BOUNDS: dict = {}  # (base config, K_obs axis) -> boundaries (several maps of one study)


def plot_gain_map(cols: dict, meta: dict, base: Config, out: str | Path, *,
                  x: str | None = None, y: str | None = None, metric: str | None = None,
                  where: dict | None = None, logc: bool | None = None,
                  title: str | None = None, threshold: float | None = None) -> Path:
    """The metric over (K_obs, K_D) with the Eq. 19 and Eq. 20 regions drawn on top.

    ``threshold``: samples whose metric is above it (or that are not ok) are marked as
    not converged (a white dot).
    """
    fig = gain_map_figure(cols, meta, base, x=x, y=y, metric=metric, where=where, logc=logc,
                          title=title, threshold=threshold)
    return _save(fig, out)


def gain_map_figure(cols: dict, meta: dict, base: Config, *, x: str | None = None,
                    y: str | None = None, metric: str | None = None,
                    where: dict | None = None, logc: bool | None = None,
                    title: str | None = None, threshold: float | None = None):
    """The Figure of :func:`plot_gain_map`."""
    from matplotlib import patheffects

    x = x or _param_by_key(meta, "controller.gains.K_obs")
    y = y or _param_by_key(meta, "controller.gains.K_D")
    if x is None or y is None:
        raise ConfigError("gain map: the study varies no controller.gains.K_obs and "
                          "controller.gains.K_D parameters (give x and y)")
    metric = metric or default_metric(cols)
    m = _floats(_column(cols, metric, "metric"))
    xv, yv = _floats(_column(cols, x, "x")), _floats(_column(cols, y, "y"))
    status = np.array([s == "ok" for s in cols["status"]])
    keep = _filter(cols, where)
    finite = m[keep & status & np.isfinite(m)]
    if logc is None:
        logc = _log_ok(finite)
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    norm = _norm(logc, vmin, vmax)
    logx = _log_ok(xv[keep]) and bool(np.all(xv[keep] > 0))
    logy = _log_ok(yv[keep]) and bool(np.all(yv[keep] > 0))
    fig = _figure(8.0, 5.6, layout="tight")
    ax = fig.subplots()
    im = _heat(ax, xv, yv, m, keep, status, norm, logx, logy)
    fig.colorbar(im, ax=ax, label=_wrap(metric_label(metric), 4.6))
    ux, uy = np.unique(xv[keep]), np.unique(yv[keep])
    xe, ye = _edges(ux, logx), _edges(uy, logy)
    xl, yl = (float(xe[0]), float(xe[-1])), (float(ye[0]), float(ye[-1]))
    kd = np.geomspace(xl[0], xl[1], 60) if logx else np.linspace(xl[0], xl[1], 60)
    b19, b20 = eq_boundaries(base, kd)
    # Eq. 20 holds above its curve: hatch the region below it (where it fails)
    lower = np.full_like(kd, yl[0])
    fail20 = np.clip(b20, yl[0], yl[1])
    ax.fill_between(kd, lower, fail20, where=b20 > yl[0], facecolor="none",
                    edgecolor=EQ20_COLOR, hatch="//", lw=0, alpha=0.9)
    outline = [patheffects.Stroke(linewidth=3.6, foreground=EQ20_OUTLINE),
               patheffects.Normal()]
    ax.plot(kd, np.where(b20 > yl[0], np.clip(b20, yl[0], yl[1]), np.nan), color=EQ20_COLOR,
            lw=2.0, path_effects=outline, gid="eq20",
            label="Eq. 20 boundary: K_D = 1/2 (|J| A_max - J^2 K_obs) sigma1 "
            "(fails in the // region)")
    if xl[0] < b19 < xl[1]:
        ax.axvspan(b19, xl[1], facecolor="none", edgecolor="orange", hatch="\\\\", lw=0)
        ax.axvline(b19, color="orange", lw=2.0, ls="--",
                   label=f"Eq. 19 boundary: K_obs = 2 sigma0/(sigma1 |J|) = {b19:.3g} "
                   "(fails in the \\\\ region)")
    elif b19 <= xl[0]:
        ax.text(0.02, 0.02, f"Eq. 19 fails everywhere (bound {b19:.3g})",
                transform=ax.transAxes, color="orange")
    if "gains.n2.holds" in cols:
        n2 = np.array([v is False for v in cols["gains.n2.holds"]])
        sel = keep & n2
        if np.any(sel):
            ax.scatter(xv[sel], yv[sel], marker="s", s=14, color="black",
                       label="exact N_2 block condition fails")
    if threshold is not None:
        nc = keep & status & np.isfinite(m) & (m > threshold)
        if np.any(nc):
            ax.scatter(xv[nc], yv[nc], marker="o", s=10, color="white", edgecolors="black",
                       linewidths=0.5,
                       label=f"not converged: {metric_label(metric)} > {threshold:g}")
    ax.plot([], [], " ", label="Eq. 19 and Eq. 20 both hold (the paper's sufficient "
            "conditions): the region free of hatching")
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(_wrap(axis_label(x, meta), 6.0))
    ax.set_ylabel(_wrap(axis_label(y, meta), 4.4))
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1,
              frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return fig


def plot_from_spec(cols: dict, meta: dict, spec: dict, out_dir: Path, base: Config) -> Path:
    """One ``[[plot]]`` table of a study spec."""
    kind = spec.get("kind", "metric")
    default = f"{kind}-{spec.get('x', 'kobs')}-{spec.get('y', '')}-{spec.get('metric', '')}"
    name = spec.get("file") or re.sub(r"[^A-Za-z0-9._-]+", "_", default).strip("_") + ".png"
    out = Path(out_dir) / name
    if kind == "gain_map":
        return plot_gain_map(cols, meta, base, out, x=spec.get("x"), y=spec.get("y"),
                             metric=spec.get("metric"), where=spec.get("where"),
                             logc=spec.get("logc"), title=spec.get("title"),
                             threshold=spec.get("threshold"))
    return plot_metric(cols, out, x=spec["x"], metric=spec.get("metric"), y=spec.get("y"),
                       by=spec.get("by"), where=spec.get("where"), logx=spec.get("logx"),
                       logy=spec.get("logy"), logc=spec.get("logc"), title=spec.get("title"),
                       meta=meta)


def sweep_plot_main(args) -> int:
    """``hydrocascade sweep-plot RESULTS [--x] [--y] [--metric] [--by] [--gain-map]``."""
    from ..config import load_config

    cols, meta = read_results(args.results)
    if "sample" not in cols or "status" not in cols:
        raise ConfigError(f"{args.results}: not a sweep results table (no sample/status "
                          "columns)")
    where = {}
    for item in args.where or []:
        if "=" not in item:
            raise ConfigError(f"--where {item!r}: expected COLUMN=VALUE")
        k, v = item.split("=", 1)
        from ..config import _parse_value

        where[k.strip()] = _parse_value(v.strip())
    src = Path(args.results)
    root = src if src.is_dir() else src.parent
    if args.gain_map:
        base_toml = root / "base.toml"
        base = load_config(base_toml) if base_toml.is_file() else load_config()
        out = Path(args.out) if args.out else root / "plots" / "gain_map.png"
        p = plot_gain_map(cols, meta, base, out, x=args.x, y=args.y, metric=args.metric,
                          where=where, title=args.title, threshold=args.threshold)
    else:
        if not args.x:
            params = meta.get("columns") or []
            if not params:
                raise ConfigError("--x: which parameter to plot against (none in the table's "
                                  "metadata)")
            args.x = params[0]
        metric = args.metric or default_metric(cols)
        out = Path(args.out) if args.out else root / "plots" / (
            re.sub(r"[^A-Za-z0-9._-]+", "_", f"{metric}-vs-{args.x}-{args.y or ''}")
            .strip("_") + ".png")
        p = plot_metric(cols, out, x=args.x, metric=metric, y=args.y, by=args.by,
                        where=where, title=args.title, meta=meta)
    print(p)
    return 0
