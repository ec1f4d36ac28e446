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

import math
import re
from pathlib import Path

import numpy as np

from .config import Config, ConfigError

__all__ = ["plot_metric", "plot_gain_map", "plot_from_spec", "sweep_plot_main",
           "default_metric"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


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


def _groups(cols: dict, by: str | None, keep: np.ndarray) -> list[tuple[str, np.ndarray]]:
    if by is None:
        return [("", keep)]
    col = _column(cols, by, "by")
    values = []
    for i, v in enumerate(col):
        if keep[i] and not any(_same(v, u) for u in values):
            values.append(v)
    return [(f"{by} = {_label(v)}", keep & np.array([_same(a, v) for a in col]))
            for v in values]


def _log_ok(a: np.ndarray) -> bool:
    a = a[np.isfinite(a)]
    return a.size > 0 and bool(np.all(a > 0)) and a.max() / a.min() > 50


def plot_metric(cols: dict, out: str | Path, *, x: str, metric: str | None = None,
                y: str | None = None, by: str | None = None, where: dict | None = None,
                logx: bool | None = None, logy: bool | None = None, logc: bool | None = None,
                title: str | None = None) -> Path:
    """A metric against ``x`` (or over ``x`` and ``y``); one PNG at ``out``."""
    plt = _plt()
    metric = metric or default_metric(cols)
    m = _floats(_column(cols, metric, "metric"))
    xv = _floats(_column(cols, x, "x"))
    status = np.array([s == "ok" for s in cols["status"]])
    keep = _filter(cols, where)
    groups = _groups(cols, by, keep)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if logx is None:
        logx = _log_ok(xv[keep])
    if y is None:
        fig, ax = plt.subplots(figsize=(7.5, 4.6))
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
        ax.set_xlabel(x)
        ax.set_ylabel(metric)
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
        fig, axes = plt.subplots(1, n, figsize=(5.2 * n + 1.0, 4.4), squeeze=False,
                                 constrained_layout=True)
        finite = m[keep & status & np.isfinite(m)]
        vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0, 1)
        norm = _norm(logc, vmin, vmax)
        im = None
        for ax, (label, sel) in zip(axes[0], groups, strict=True):
            im = _heat(ax, xv, yv, m, sel, status, norm, logx, logy)
            ax.set_xlabel(x)
            ax.set_ylabel(y)
            ax.set_title(label, fontsize=9)
        if im is not None:
            fig.colorbar(im, ax=list(axes[0]), label=metric, shrink=0.9)
    if title:
        fig.suptitle(title, fontsize=10)
    if y is None:
        fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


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

    from .config import to_toml
    from .gains import evaluate

    key = (to_toml(base), tuple(float(k) for k in k_obs))
    if key in _BOUNDS:
        b19, b20 = _BOUNDS[key]
        return b19, b20.copy()
    b19 = math.inf
    b20 = np.full(k_obs.size, -math.inf)
    for i, k in enumerate(k_obs):
        g = dataclasses.replace(base.controller.gains, K_obs=float(k))
        cfg = dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                         gains=g))
        for c in evaluate(cfg):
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
    plt = _plt()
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
    fig, ax = plt.subplots(figsize=(8.0, 5.6))
    im = _heat(ax, xv, yv, m, keep, status, norm, logx, logy)
    fig.colorbar(im, ax=ax, label=metric)
    ux, uy = np.unique(xv[keep]), np.unique(yv[keep])
    xe, ye = _edges(ux, logx), _edges(uy, logy)
    xl, yl = (float(xe[0]), float(xe[-1])), (float(ye[0]), float(ye[-1]))
    kd = np.geomspace(xl[0], xl[1], 60) if logx else np.linspace(xl[0], xl[1], 60)
    b19, b20 = eq_boundaries(base, kd)
    # Eq. 20 holds above its curve: hatch the region below it (where it fails)
    lower = np.full_like(kd, yl[0])
    fail20 = np.clip(b20, yl[0], yl[1])
    ax.fill_between(kd, lower, fail20, where=b20 > yl[0], facecolor="none",
                    edgecolor="white", hatch="//", lw=0, alpha=0.9)
    ax.plot(kd, np.where(b20 > yl[0], np.clip(b20, yl[0], yl[1]), np.nan), color="white",
            lw=2.0, label="Eq. 20 boundary: K_D = 1/2 (|J| A_max - J^2 K_obs) sigma1 "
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
                       linewidths=0.5, label=f"not converged: {metric} > {threshold:g}")
    ax.plot([], [], " ", label="Eq. 19 and Eq. 20 both hold (the paper's sufficient "
            "conditions): the region free of hatching")
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1,
              frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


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
                       logy=spec.get("logy"), logc=spec.get("logc"), title=spec.get("title"))


def sweep_plot_main(args) -> int:
    """``hydrocascade sweep-plot RESULTS [--x] [--y] [--metric] [--by] [--gain-map]``."""
    from .config import load_config
    from .sweep import read_results

    cols, meta = read_results(args.results)
    if "sample" not in cols or "status" not in cols:
        raise ConfigError(f"{args.results}: not a sweep results table (no sample/status "
                          "columns)")
    where = {}
    for item in args.where or []:
        if "=" not in item:
            raise ConfigError(f"--where {item!r}: expected COLUMN=VALUE")
        k, v = item.split("=", 1)
        from .config import _parse_value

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
                        where=where, title=args.title)
    print(p)
    return 0
