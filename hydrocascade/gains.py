"""The paper's gain conditions (Eq. 19, 20) and LuGre passivity, for a configuration.

For each cylinder i and each direction of motion (the friction parameters differ):

* Eq. 19 (= A18):  K_obs < 2 sigma0 / (sigma1 |J-bar|)
* Eq. 20 as printed (= A21):  K_D > 1/2 (|J-bar| A^_max - J-bar^2 K_obs) sigma1,
  with A^_max = sigma0 m(ydot_max) ydot_max / g_ss(ydot_max) (alpha^ <= 1, Eq. 13);
* Eq. 20 from A20, the Gershgorin row it comes from solved for K_D:
  K_D > 1/2 |J-bar| sigma1 A^_max - J-bar^2 sigma1 K_obs (the printed form halves the
  second term, docs/errata.md E20);
* the exact condition that Eq. 19-20 bound from Gershgorin's theorem: the 2x2 block
  [[K_D + J^2 sigma1 K_obs, J sigma1 A/2], [J sigma1 A/2, sigma0 A / K_obs]] of N_2
  (Eq. A15) is positive definite;
* Barabanov and Ortega (2000): sigma1 <= sigma2 F_c / (F_s - F_c).

The motion the conditions need (:class:`Motion`): |J-bar| at its largest and the largest
actuator speed in each direction (the '+' set applies while the piston extends, the '-'
set while it retracts), from the reference trajectory (:func:`reference_motion`) or from
a run's own log (:func:`run_motion`), unless a speed bound is given. A direction in which
the piston never moves has A^ = 0 (Eq. 13): N_2's coupling entries vanish and the
conditions on A^_max, which the appendix states for ydot != 0, hold trivially; they are
reported as not applicable, with that reason.

With pressure-dependent friction (``friction.pressure.enabled``; paper 2.3, 3.4) sigma0,
sigma1 and F_c scale with the mean chamber pressure (p_a + p_b) / 2, and every condition
is evaluated at its worst over the mean pressures the run saw (from a run) or over
[cavitation floor, supply pressure] (without one): Eq. 19 where sigma0/sigma1 is
smallest, Eq. 20 where its bound is largest (the paper's remark in 3.4). The scale
factors are piecewise affine in the pressure, so the candidates are the range's ends,
the points where a factor reaches its floor, and 201 points between.

Gershgorin's theorem is applied to a matrix whose entries carry different units
(docs/errata.md, E9), so Eq. 20 is sufficient, and far from necessary: the exact block
condition is reported beside it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import friction as fr
from .config import Config, ConfigError, cylinder_sections, to_dict
from .model import build_model, cylinder_kinematics
from .stability import n2_matrix
from .trajectory import make_trajectory

#: pressures evaluated between the ends of the mean-pressure range (plus the floor points)
PRESSURE_SAMPLES = 201
NOT_APPLICABLE = "not applicable"


@dataclass
class Condition:
    name: str
    cylinder: str
    direction: str  # "+", "-" or ""
    holds: bool  # True also where the condition does not apply (it holds trivially)
    value: float  # the side being bounded
    bound: float  # the bound it is compared with
    text: str
    applicable: bool = True
    reason: str = ""  # why it does not apply
    inputs: dict = field(default_factory=dict)  # J-bar, speed, pressure, sigma0, sigma1 used

    @property
    def status(self) -> str:
        """'holds', 'FAILS' or 'not applicable'."""
        if not self.applicable:
            return NOT_APPLICABLE
        return "holds" if self.holds else "FAILS"

    def as_dict(self) -> dict:
        return {"name": self.name, "cylinder": self.cylinder, "direction": self.direction,
                "holds": self.holds, "applicable": self.applicable, "status": self.status,
                "value": self.value, "bound": self.bound, "text": self.text,
                "reason": self.reason, **self.inputs}


@dataclass
class Motion:
    """What the gain conditions need from the motion, per cylinder (model order).

    ``jbar``: largest |J-bar_ii| (m/rad; m/m for a slide joint); ``speed_plus`` and
    ``speed_minus``: largest extension and retraction speed (m/s, both >= 0); ``p_mean``:
    (n, 2) smallest and largest mean chamber pressure (p_a + p_b) / 2 in Pa, or None
    where not measured (the reference); ``source``: where it comes from.
    """

    source: str
    cylinders: list[str]
    jbar: np.ndarray
    speed_plus: np.ndarray
    speed_minus: np.ndarray
    p_mean: np.ndarray | None = None
    duration: float = 0.0  # s, the span of the samples
    samples: int = 0
    status: str = ""  # a run's final status (ok, diverged, interrupted, ...)

    def speed(self, i: int, direction: str) -> float:
        return float(self.speed_plus[i] if direction == "+" else self.speed_minus[i])

    def as_dict(self) -> dict:
        out = {"source": self.source, "duration": self.duration, "samples": self.samples,
               "status": self.status, "cylinders": {}}
        for i, c in enumerate(self.cylinders):
            d = {"jbar_max": float(self.jbar[i]), "speed_max_extension": float(self.speed_plus[i]),
                 "speed_max_retraction": float(self.speed_minus[i])}
            if self.p_mean is not None:
                d["p_mean_min"], d["p_mean_max"] = (float(x) for x in self.p_mean[i])
            out["cylinders"][c] = d
        return out


def reference_motion(cfg: Config, samples: int = 2001) -> Motion:
    """Largest |J-bar_ii| and the largest speeds |J-bar qdot_d| of each cylinder, in each
    direction, along the reference trajectory (``samples`` points)."""
    arm = build_model(cfg)
    traj = make_trajectory(cfg, arm.n_joints)
    t_end = max(cfg.trajectory.t_return, cfg.trajectory.t_move)
    if cfg.trajectory.kind != "paper":  # waypoints, CSV, identification: the whole run
        t_end = cfg.simulation.duration
    ref = traj.evaluate_many(np.linspace(0.0, t_end, samples))
    kin = cylinder_kinematics(arm, ref[:, 0], ref[:, 1])
    jmax = np.abs(np.diagonal(kin.jbar, axis1=1, axis2=2)).max(axis=0)
    vplus = np.maximum(kin.ydot.max(axis=0), 0.0)
    vminus = np.maximum(-kin.ydot.min(axis=0), 0.0)
    return Motion("reference", list(arm.cylinder_names), jmax, vplus + 0.0, vminus + 0.0,
                  duration=float(t_end), samples=int(samples))


def reference_kinematics(cfg: Config, samples: int = 2001) -> tuple[np.ndarray, np.ndarray]:
    """Largest |J-bar_ii| and |ydot_d| (either direction) of each cylinder along the
    reference trajectory."""
    m = reference_motion(cfg, samples)
    return m.jbar, np.maximum(m.speed_plus, m.speed_minus)


def kinematics_key(cfg: Config) -> str:
    """What :func:`reference_motion` reads: the configuration without its controller,
    sensor and logging sections (gains, sensor seeds and log rates do not move the
    reference), as text; two configurations with the same key have the same motion (the
    files they name unchanged)."""
    d = to_dict(cfg)
    for section in ("controller", "sensors", "logging"):
        d.pop(section)
    return json.dumps(d, sort_keys=True, default=str)


def run_files(path: str | Path) -> tuple[Path, Path]:
    """(run.mcap, config.toml) of a run directory (or of the directory of a run.mcap)."""
    p = Path(path)
    d = p.parent if p.is_file() and p.suffix == ".mcap" else p
    if not d.is_dir():
        raise ConfigError(f"--from {path}: no such run directory (expected a directory written "
                          "by 'hydrocascade simulate', holding run.mcap and config.toml)")
    mcap = p if p.is_file() else d / "run.mcap"
    missing = [f.name for f in (mcap, d / "config.toml") if not f.is_file()]
    if missing:
        tail = "; a run written with --no-mcap has no run.mcap" if "run.mcap" in missing else ""
        raise ConfigError(f"--from {path}: the run directory has no {' and no '.join(missing)} "
                          f"(a run directory written by 'hydrocascade simulate' holds both{tail})")
    return mcap, d / "config.toml"


def run_motion(mcap: str | Path, cfg: Config) -> Motion:
    """The run's own largest piston speeds in each direction, largest |J-bar_ii| over the
    joint angles it went through, and the range of its mean chamber pressures, per
    cylinder, from its ``run.mcap`` (``cfg``: the run's configuration, for the model)."""
    from .logs import load_run

    try:
        run = load_run(mcap, topics=["/arm/state", "/cylinder/state"])
    except (FileNotFoundError, ValueError) as e:
        raise ConfigError(f"{mcap}: not a readable run log ({e})") from None
    arm = build_model(cfg)
    names = list(arm.cylinder_names)
    if run.cylinder_names != names or run.joint_names != list(arm.joint_names):
        raise ConfigError(
            f"{mcap}: the log's cylinders {run.cylinder_names} and joints {run.joint_names} "
            f"are not the configuration's ({names}, {list(arm.joint_names)}); use the run's "
            "own config.toml (and no --rig or --set that changes the arm)")
    cyl, arms = run.topics.get("/cylinder/state", {}), run.topics.get("/arm/state", {})
    need = [("/cylinder/state", k, cyl) for k in ("ydot", "p_a", "p_b")] + [
        ("/arm/state", "q", arms)]
    lost = [f"{t} {k}" for t, k, top in need if k not in top]
    if lost or len(run) == 0:
        raise ConfigError(f"{mcap}: the log has no samples of {', '.join(lost) or 'any field'}")
    ok = np.ones(len(run), dtype=bool)
    for a in (cyl["ydot"], cyl["p_a"], cyl["p_b"], arms["q"]):
        ok &= np.all(np.isfinite(a), axis=1)
    ydot = cyl["ydot"][ok]
    p_mean = 0.5 * (cyl["p_a"] + cyl["p_b"])[ok]
    q = arms["q"][ok]
    if ydot.shape[0] == 0:
        raise ConfigError(f"{mcap}: the log has no finite samples")
    jbar = cylinder_kinematics(arm, q).jbar
    jmax = np.abs(np.diagonal(jbar, axis1=1, axis2=2)).max(axis=0)
    span = float(run.time[ok][-1] - run.time[ok][0]) if ydot.shape[0] > 1 else 0.0
    return Motion(f"run {Path(mcap).parent}", names, jmax,
                  np.maximum(ydot.max(axis=0), 0.0) + 0.0,
                  np.maximum(-ydot.min(axis=0), 0.0) + 0.0,
                  np.stack([p_mean.min(axis=0), p_mean.max(axis=0)], axis=1),
                  duration=span, samples=int(ydot.shape[0]),
                  status=run.status or "not closed (the writer was stopped)")


def pressure_range(cfg: Config, motion: Motion, i: int) -> tuple[float, float, str] | None:
    """The mean chamber pressures (Pa) over which pressure-dependent friction is taken at
    its worst for cylinder ``i``: the run's, else [cavitation floor, supply pressure].
    None when the friction does not depend on pressure."""
    if not cfg.friction.pressure.enabled:
        return None
    if motion.p_mean is not None:
        lo, hi = (float(x) for x in motion.p_mean[i])
        return lo, hi, "the run's mean chamber pressures"
    c, v, _f = cylinder_sections(cfg, motion.cylinders[i])
    return (float(c.cavitation_pressure), float(v.supply_pressure),
            "cavitation floor to supply pressure")


def _pressure_candidates(cfg: Config, lo: float, hi: float) -> np.ndarray:
    p = cfg.friction.pressure
    pts = [lo, hi, *np.linspace(lo, hi, PRESSURE_SAMPLES)]
    for k in (p.k_sigma0, p.k_sigma1, p.k_F_c):
        if k != 0.0:  # where 1 + k (p - p_ref) reaches the floor 0.05
            b = p.p_ref + (0.05 - 1.0) / k
            if lo < b < hi:
                pts.append(b)
    return np.unique(np.asarray(pts, dtype=float))


def _scaled(cfg: Config, s, p_mean: float | None) -> tuple[float, float, float, float]:
    """(sigma0, sigma1, F_c, F_s) of one direction's set at mean chamber pressure p_mean."""
    if p_mean is None:
        return s.sigma0, s.sigma1, s.F_c, s.F_s
    p = cfg.friction.pressure
    return fr.pressure_scaled(s.sigma0, s.sigma1, s.F_c, s.F_s,
                              fr.pressure_scale(p_mean, p.p_ref, p.k_sigma0),
                              fr.pressure_scale(p_mean, p.p_ref, p.k_sigma1),
                              fr.pressure_scale(p_mean, p.p_ref, p.k_F_c))


def _numbers(g, J: float, v: float, s, s0: float, s1: float, fc: float, fs: float) -> dict:
    """Every quantity of the conditions for one parameter set (SI units)."""
    K_obs, K_D = g.K_obs, g.K_D
    gss = fc + (fs - fc) * math.exp(-(v / s.v_s) ** 2)
    a_max = s0 * (2.0 / math.pi * math.atan(g.k_v * v)) * v / gss
    # the s0 / z~ block of N_2 (Eq. A15) from the one function that builds N_2
    N = np.zeros((4, 4))
    n2_matrix(K_D, g.K_P1, g.Lambda, g.K_P, K_obs, np.array([[J]]), np.array([s0]),
              np.array([s1]), np.array([a_max]), N)
    d11, off, d22 = float(N[0, 0]), float(N[0, 2]), float(N[2, 2])
    return {
        "bound19": 2.0 * s0 / (s1 * J) if s1 > 0 and J > 0 else math.inf,
        "a_max": a_max,
        "bound20": 0.5 * (J * a_max - J * J * K_obs) * s1,
        "bound20_a20": 0.5 * J * s1 * a_max - J * J * s1 * K_obs,
        "lhs": d11 * d22 if math.isfinite(d22) else math.inf, "rhs": off * off,
        "block": d11 > 0 and (not math.isfinite(d22) or d11 * d22 - off * off > 0),
        "passivity": s.sigma2 * fc / (fs - fc) if fs > fc else math.inf,
    }


def _badness(name: str, n: dict, g, s1: float) -> float:
    """How close a condition is to failing (larger is worse), to pick the worst pressure."""
    if name == "Eq. 19":
        return g.K_obs / n["bound19"] if n["bound19"] > 0 else math.inf
    if name == "Eq. 20":
        return n["bound20"]
    if name == "Eq. 20 from A20":
        return n["bound20_a20"]
    if name == "N_2 block positive definite":
        return n["rhs"] / n["lhs"] if n["lhs"] > 0 else math.inf
    return s1 / n["passivity"] if n["passivity"] > 0 else math.inf


CONDITIONS = ("Eq. 19", "Eq. 20", "Eq. 20 from A20", "N_2 block positive definite",
              "LuGre passivity")


def evaluate(cfg: Config, ydot_max: float | None = None,
             motion: Motion | None = None) -> list[Condition]:
    """Every condition for every cylinder and direction.

    ``motion``: the motion to evaluate them for (default: the reference's,
    :func:`reference_motion`); ``ydot_max``: one speed bound (m/s) for every cylinder and
    direction instead of the motion's speeds.
    """
    g = cfg.controller.gains
    if motion is None:
        motion = reference_motion(cfg)
    if ydot_max is not None and not (math.isfinite(ydot_max) and ydot_max >= 0.0):
        raise ConfigError(f"--ydot-max {ydot_max}: must be a speed >= 0 in m/s")
    out: list[Condition] = []
    for i, cyl in enumerate(motion.cylinders):
        J = float(motion.jbar[i])
        fric = cylinder_sections(cfg, cyl)[2]  # the cylinder's own friction sets
        prange = pressure_range(cfg, motion, i)
        for direction, s in (("+", fric.plus), ("-", fric.minus)):
            v = float(ydot_max) if ydot_max is not None else motion.speed(i, direction)
            out.extend(_direction(cfg, g, cyl, direction, s, J, v, prange, motion.source,
                                  ydot_max is not None))
    return out


def _direction(cfg, g, cyl, direction, s, J, v, prange, source, given) -> list[Condition]:
    pressures: list[float | None] = [None]
    if prange is not None:
        pressures = [float(p) for p in _pressure_candidates(cfg, prange[0], prange[1])]
    # the worst pressure of each condition
    worst: dict[str, tuple[float, float | None, tuple, dict]] = {}
    for p in pressures:
        sc = _scaled(cfg, s, p)
        n = _numbers(g, J, v, s, *sc)
        for name in CONDITIONS:
            b = _badness(name, n, g, sc[1])
            # strictly worse: a tie (a ratio that does not depend on the pressure, up to
            # rounding) keeps the first candidate, the low end of the range
            if name not in worst or b > worst[name][0] + 1e-9 * abs(worst[name][0]):
                worst[name] = (b, p, sc, n)
    what = ("the speed bound given" if given else
            "the reference's largest speed" if source == "reference" else
            "the run's largest speed")
    way = "extension" if direction == "+" else "retraction"
    moving = v > 0.0
    idle = (f"holds trivially: {cyl} does not move in {way} ({what} is 0 m/s), so A^ = 0 "
            "(Eq. 13), N_2's coupling entries J-bar sigma1 A^/2 vanish, and the appendix "
            "states this condition for ydot != 0 only (before Eq. A17)")
    out = []
    for name in CONDITIONS:
        _b, p, (s0, s1, fc, fs), n = worst[name]
        at = ""
        if p is not None:
            at = (f"; worst at mean chamber pressure {p / 1e5:.4g} bar of "
                  f"[{prange[0] / 1e5:.4g}, {prange[1] / 1e5:.4g}] bar ({prange[2]}): "
                  f"sigma0 = {s0:.4g} N/m, sigma1 = {s1:.4g} N s/m, F_c = {fc:.4g} N")
        inputs = {"jbar": J, "ydot_max": v, "speed_from": what, "sigma0": float(s0),
                  "sigma1": float(s1), "F_c": float(fc), "p_mean": p}
        kin = f"|J| = {J:.4g} m/rad, ydot_max = {v:.4g} m/s ({what}), A_max = {n['a_max']:.4g} 1/s"
        if name == "Eq. 19":
            c = Condition(name, cyl, direction, g.K_obs < n["bound19"], g.K_obs, n["bound19"],
                          f"requires K_obs < 2 sigma0/(sigma1 |J|) = {n['bound19']:.4g} (SI "
                          f"units, docs/errata.md E19), K_obs = {g.K_obs:g} (|J| = {J:.4g} "
                          f"m/rad){at}", inputs=inputs)
        elif name == "Eq. 20":
            c = Condition(name, cyl, direction, g.K_D > n["bound20"], g.K_D, n["bound20"],
                          f"requires K_D > 1/2 (|J| A_max - J^2 K_obs) sigma1 = "
                          f"{n['bound20']:.4g} as printed, K_D = {g.K_D:g} ({kin}; a "
                          f"sufficient condition only, docs/errata.md E9){at}", inputs=inputs)
        elif name == "Eq. 20 from A20":
            c = Condition(name, cyl, direction, g.K_D > n["bound20_a20"], g.K_D,
                          n["bound20_a20"],
                          f"requires K_D > 1/2 |J| sigma1 A_max - J^2 sigma1 K_obs = "
                          f"{n['bound20_a20']:.4g} (Eq. A20 solved for K_D; the printed Eq. 20 "
                          f"halves the J^2 sigma1 K_obs term and lies "
                          f"{n['bound20'] - n['bound20_a20']:.4g} above it, docs/errata.md "
                          f"E20), K_D = {g.K_D:g}{at}", inputs=inputs)
        elif name == "N_2 block positive definite":
            c = Condition(name, cyl, direction, bool(n["block"]), n["lhs"], n["rhs"],
                          f"requires (K_D + J^2 sigma1 K_obs)(sigma0 A_max / K_obs) > "
                          f"(J sigma1 A_max / 2)^2 = {n['rhs']:.4g}, left side = "
                          f"{n['lhs']:.4g}{at}", inputs=inputs)
        else:
            c = Condition(name, cyl, direction, s1 <= n["passivity"], s1, n["passivity"],
                          f"requires sigma1 <= sigma2 F_c/(F_s - F_c) = {n['passivity']:.4g} "
                          f"N s/m, sigma1 = {s1:.4g} N s/m{at}", inputs=inputs)
        c.holds, c.value, c.bound = bool(c.holds), float(c.value), float(c.bound)
        if not moving and name in ("Eq. 20", "Eq. 20 from A20", "N_2 block positive definite"):
            c.holds, c.applicable, c.reason = True, False, idle
        out.append(c)
    return out


def format_motion(motion: Motion, reference: Motion | None = None) -> str:
    """The motion the conditions were evaluated for, per cylinder, beside the reference's."""
    mm = 1e3
    lines = [f"motion from {motion.source}"
             + (f" ({motion.duration:.3f} s, {motion.samples} samples"
                + (f", status {motion.status}" if motion.status else "") + ")"
                if motion.samples else "")
             + (", against the reference trajectory's" if reference is not None else "") + ":"]
    for i, c in enumerate(motion.cylinders):
        parts = []
        for lab, arr, rarr in (("extension", motion.speed_plus, None if reference is None
                                else reference.speed_plus),
                               ("retraction", motion.speed_minus, None if reference is None
                                else reference.speed_minus)):
            ref = f" (reference {rarr[i] * mm:.5g})" if rarr is not None else ""
            parts.append(f"largest {lab} speed {arr[i] * mm:.5g} mm/s{ref}")
        ref = f" (reference {reference.jbar[i]:.4g})" if reference is not None else ""
        parts.append(f"largest |J-bar| {motion.jbar[i]:.4g} m/rad{ref}")
        if motion.p_mean is not None:
            parts.append(f"mean chamber pressure {motion.p_mean[i, 0] / 1e5:.4g}-"
                         f"{motion.p_mean[i, 1] / 1e5:.4g} bar")
        lines.append(f"  {c}: " + ", ".join(parts))
    return "\n".join(lines)


def format_report(conds: list[Condition]) -> str:
    lines = []
    for c in conds:
        mark = {"holds": "holds ", "FAILS": "FAILS ", NOT_APPLICABLE: "n/a   "}[c.status]
        d = f" ({c.direction})" if c.direction else ""
        margin = ""
        if c.applicable and math.isfinite(c.bound) and c.bound != 0:
            margin = f"  [value/bound = {c.value / c.bound:.3g}]"
        text = c.text if c.applicable else f"{NOT_APPLICABLE}: {c.reason}"
        lines.append(f"{mark} {c.name:<28} {c.cylinder}{d}: {text}{margin}")
    return "\n".join(lines)
