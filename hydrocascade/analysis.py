"""Run metrics, computed block by block (memory flat in run length): the sums, extrema
and counts of a block in one compiled pass over its rows, in the run's order
(:func:`accumulate_block`), so the metrics do not depend on how the run is cut into
blocks.

The same :class:`MetricsAccumulator` runs inside the simulation (for
``summary.json``) and over MCAP logs (``hydrocascade analyze``), so the two
agree by construction. Metrics (SI units):

* ``joints.<name>``: ``rms_error``, ``max_abs_error`` of q - q_d over the run, and per
  phase of the trajectory (motion, hold, return, rest): ``phases.<phase>.rms_error``,
  ``.max_abs_error``; ``steady_state_error``: mean of q - q_d over the last second of each
  hold (hold, rest);
* ``cylinders.<name>``: peak and lowest chamber pressures, valve saturation time,
  dead-zone dwell time (spool inside the overlap, opening 0), and, for a controller that
  logs ``f_friction_estimate``, RMS and max of the friction estimate error f_f hat - f_f;
* ``lyapunov`` (a controller that logs ``lyapunov_V``, the cascade): max, final, and mean
  over the last second of V (Eq. A11).

``joints.<name>.reference_span`` is the distance the reference covers (max q_d - min q_d).
:func:`run_warnings` turns metrics and event counts into the run's physical findings
(``warnings`` in ``summary.json``): a run can end "ok" and still not be a run of a
working rig. :data:`SUMMARY_UNITS` is the unit of every metric and event by its name.

Statistics of a whole run, from its kept history, that a study adds to each row
(``hydrocascade sweep``, docs/studies.md): :func:`hold_friction_stats` (the friction
estimate over each hold, ``ffhat.*``), :func:`residual_stats` (the residual set over the
last second, ``residual.*``) and :func:`gain_stats` (the gain conditions of the run's
configuration, ``gains.*``); :class:`HistoryRecorder` keeps just the fields they read.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._jit import jit, jit_inline
from .recorders.base import LogBlock

STEADY_WINDOW = 1.0  # s at the end of each hold

#: a valve command at its limit for more than this fraction of a run: the valve was
#: fully open most of the time, the controller no longer shaped the motion
SATURATION_FRACTION = 0.5
#: an RMS tracking error above this fraction of the distance the reference covers ...
TRACKING_FRACTION = 0.1
#: ... and above this (rad) is not tracking (the paper's run without friction
#: compensation: 1.5e-3 rad, 0.6 % of its 0.26 rad)
TRACKING_FLOOR = 0.01

LYAPUNOV_UNIT = "J (with unit weight on N^2)"
#: the unit of every metric and event of ``summary.json``, by its name (``section.name``
#: where the name alone is ambiguous; "1": a count or a ratio, sample counts are rows of
#: the log, at logging.rate)
SUMMARY_UNITS = {
    "t_end": "s", "wall_time": "s", "duration": "s", "samples": "1",
    "rms_error": "rad", "max_abs_error": "rad", "steady_state_error": "rad",
    "reference_span": "rad",
    "p_a_max": "Pa", "p_b_max": "Pa", "p_a_min": "Pa", "p_b_min": "Pa",
    "valve_saturation_time": "s", "deadzone_dwell_time": "s",
    "friction_estimate_rms_error": "N", "friction_estimate_max_error": "N",
    "lyapunov.max": LYAPUNOV_UNIT, "lyapunov.final": LYAPUNOV_UNIT,
    "lyapunov.final_second_mean": LYAPUNOV_UNIT,
    "cavitation_samples": "1", "end_stop_samples": "1", "valve_saturation_samples": "1",
    "mujoco_warnings": "1", "end_stop_contacts": "1", "end_stop_max_speed": "m/s",
}


class MetricSums(NamedTuple):
    """The running sums, extrema and counts of :class:`MetricsAccumulator` (what
    :func:`accumulate_block` adds each block to). SI units; ``n_j`` joints, ``n_c``
    cylinders, ``n_p`` phases.

    ``n`` (int64[1]) rows so far; ``sq``, ``maxabs`` (n_j,) the sum of e^2 and the max |e|
    of the joint error e = q - q_d [rad^2, rad]; ``phase_t`` (n_p, 2) each phase's window
    [t0, t1) [s] and ``ph_n`` (n_p,), ``ph_sq``, ``ph_max`` (n_p, n_j) the same per phase;
    ``p_max``, ``p_min`` (2, n_c) the extreme chamber pressures (rows p_a, p_b) [Pa];
    ``sat`` (n_c,) rows with |u| >= ``u_max`` - 1e-12 (``u_max`` (1,) [V]), ``dwell`` rows
    with the valve closed (opening 0); ``ff_sq``, ``ff_max`` (n_c,) the sum of squares and
    the max of |f_f hat - f_f| [N^2, N]; ``qd_min``, ``qd_max`` (n_j,) the reference's range
    [rad]; ``V_max`` (1,) the largest V [J] (0 before any).
    """

    n: np.ndarray
    sq: np.ndarray
    maxabs: np.ndarray
    phase_t: np.ndarray
    ph_n: np.ndarray
    ph_sq: np.ndarray
    ph_max: np.ndarray
    p_max: np.ndarray
    p_min: np.ndarray
    u_max: np.ndarray
    sat: np.ndarray
    dwell: np.ndarray
    ff_sq: np.ndarray
    ff_max: np.ndarray
    qd_min: np.ndarray
    qd_max: np.ndarray
    V_max: np.ndarray


class BlockColumns(NamedTuple):
    """The columns of a block the metrics read (rows k): ``time_ns`` (k,) [ns]; ``e``,
    ``qd`` (k, n_j) [rad] (``qd`` with 0 rows: not logged); ``p_a``, ``p_b``, ``u``,
    ``opening`` (k, n_c) [Pa, V, m]; ``ff_hat``, ``ff`` (k, n_c) [N] and ``V`` (k,) [J]
    (0 rows: the controller does not log them)."""

    time_ns: np.ndarray
    e: np.ndarray
    qd: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    u: np.ndarray
    opening: np.ndarray
    ff_hat: np.ndarray
    ff: np.ndarray
    V: np.ndarray


@jit_inline
def _raise_max(m, i, a):
    """m[i] = max(m[i], a), a NaN kept (as numpy's maximum keeps it)."""
    if a > m[i] or a != a:
        m[i] = a


@jit_inline
def _lower_min(m, i, a):
    """m[i] = min(m[i], a), a NaN kept."""
    if a < m[i] or a != a:
        m[i] = a


@jit
def accumulate_block(b, s):
    """Add the rows of block ``b`` (:class:`BlockColumns`) to the sums ``s``
    (:class:`MetricSums`), row by row in the order of the run: the sums do not depend on
    how the run is cut into blocks (the metrics of a log equal the run's own, bit for bit,
    whatever the block size). A row at t = time_ns 1e-9 [s] belongs to phase p when
    t0 <= t < t1."""
    k = b.time_ns.shape[0]
    nj = b.e.shape[1]
    nc = b.p_a.shape[1]
    n_ph = s.phase_t.shape[0]
    has_qd = b.qd.shape[0] > 0
    has_ff = b.ff_hat.shape[0] > 0
    has_V = b.V.shape[0] > 0
    lim = s.u_max[0] - 1e-12
    for r in range(k):
        t = b.time_ns[r] * 1e-9
        for j in range(nj):
            e = b.e[r, j]
            s.sq[j] += e * e
            _raise_max(s.maxabs, j, abs(e))
            if has_qd:
                _lower_min(s.qd_min, j, b.qd[r, j])
                _raise_max(s.qd_max, j, b.qd[r, j])
        for p in range(n_ph):
            if s.phase_t[p, 0] <= t < s.phase_t[p, 1]:
                s.ph_n[p] += 1.0
                for j in range(nj):
                    e = b.e[r, j]
                    s.ph_sq[p, j] += e * e
                    _raise_max(s.ph_max[p], j, abs(e))
        for i in range(nc):
            _raise_max(s.p_max[0], i, b.p_a[r, i])
            _raise_max(s.p_max[1], i, b.p_b[r, i])
            _lower_min(s.p_min[0], i, b.p_a[r, i])
            _lower_min(s.p_min[1], i, b.p_b[r, i])
            if abs(b.u[r, i]) >= lim:
                s.sat[i] += 1.0
            if b.opening[r, i] == 0.0:
                s.dwell[i] += 1.0
            if has_ff:
                de = b.ff_hat[r, i] - b.ff[r, i]
                s.ff_sq[i] += de * de
                _raise_max(s.ff_max, i, abs(de))
        if has_V:
            _raise_max(s.V_max, 0, b.V[r])
    s.n[0] += k


def _rows2(a: np.ndarray | None, k: int, n: int) -> np.ndarray:
    """A field as (k, n) float64 (a scalar field (k,) as (k, 1)); None: (0, n)."""
    if a is None:
        return np.zeros((0, n))
    a = np.asarray(a, dtype=float)
    return a.reshape(k, -1) if a.ndim == 1 else a


class MetricsAccumulator:
    """Streaming metrics over the blocks of one run (the sums and extrema compiled,
    :func:`accumulate_block`; the trailing windows of the steady state and of V here)."""

    def __init__(self, phases: list[tuple[str, float, float]], joint_names: list[str],
                 cylinder_names: list[str], command_limit: float, duration: float | None = None):
        self.phases = phases
        self.joints = list(joint_names)
        self.cyls = list(cylinder_names)
        self.u_max = command_limit
        self.duration = duration
        nj, nc, n_ph = len(self.joints), len(self.cyls), len(phases)
        self.sums = MetricSums(
            n=np.zeros(1, dtype=np.int64), sq=np.zeros(nj), maxabs=np.zeros(nj),
            phase_t=np.array([[t0, t1] for _, t0, t1 in phases], dtype=float).reshape(n_ph, 2),
            ph_n=np.zeros(n_ph), ph_sq=np.zeros((n_ph, nj)), ph_max=np.zeros((n_ph, nj)),
            p_max=np.full((2, nc), -np.inf), p_min=np.full((2, nc), np.inf),
            u_max=np.array([float(command_limit)]), sat=np.zeros(nc), dwell=np.zeros(nc),
            ff_sq=np.zeros(nc), ff_max=np.zeros(nc), qd_min=np.full(nj, np.inf),
            qd_max=np.full(nj, -np.inf), V_max=np.zeros(1))
        # steady state: a trailing window per hold, kept as (t, e) rows of the last second
        self._tail: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {
            name: [] for name, *_ in phases if name in ("hold", "rest")}
        self._tail_phases = [(name, t0, t1) for name, t0, t1 in phases if name in self._tail]
        self.has_ff = False
        self.V_last = 0.0
        self._V_tail: list[tuple[np.ndarray, np.ndarray]] = []
        self.dt = None
        self.t_last = 0.0

    @property
    def n(self) -> int:
        return int(self.sums.n[0])

    def update(self, block: LogBlock) -> None:
        k = len(block)
        if k == 0:
            return
        tns = block.time_ns
        if self.dt is None or (k > 1 and self.dt == 0.0):
            self.dt = float(tns[1] * 1e-9 - tns[0] * 1e-9) if k > 1 else 0.0
        arm = block.topics["/arm/state"]
        cyl = block.topics["/cylinder/state"]
        ctl = block.topics.get("/controller/state", {})
        nj, nc = len(self.joints), len(self.cyls)
        e = _rows2(arm["q_error"], k, nj)
        ff_hat = ctl.get("f_friction_estimate")
        V = ctl.get("lyapunov_V")
        if ff_hat is not None:  # a controller that estimates friction
            self.has_ff = True
        ff = cyl["f_friction"] if ff_hat is not None else None
        accumulate_block(BlockColumns(
            time_ns=np.asarray(tns, dtype=np.int64), e=e,
            qd=_rows2(arm.get("q_desired"), k, nj),
            p_a=_rows2(cyl["p_a"], k, nc), p_b=_rows2(cyl["p_b"], k, nc),
            u=_rows2(cyl["valve_command"], k, nc), opening=_rows2(cyl["opening"], k, nc),
            ff_hat=_rows2(ff_hat, k, nc), ff=_rows2(ff, k, nc),
            V=np.zeros(0) if V is None else np.asarray(V, dtype=float)), self.sums)
        t_lo, t_hi = tns[0] * 1e-9, tns[-1] * 1e-9
        t = None
        for name, t0, t1 in self._tail_phases:
            if t_hi < t0 or t_lo >= t1:
                continue
            if t is None:
                t = tns * 1e-9
            sel = (t >= t0) & (t < t1)
            if not np.any(sel):
                continue
            ts = t[sel]
            self._tail[name].append((ts, e[sel]))  # boolean indexing copies
            self._trim(self._tail[name], min(t1, ts[-1]))
        if V is not None:  # a controller that reports the Lyapunov function
            self.V_last = float(V[-1])
            self._V_tail.append((tns * 1e-9 if t is None else t, np.array(V, dtype=float)))
            self._trim(self._V_tail, float(t_hi))
        self.t_last = float(t_hi)

    @staticmethod
    def _trim(rows: list, t_end: float) -> None:
        while rows and rows[0][0][-1] < t_end - STEADY_WINDOW:
            rows.pop(0)

    def result(self) -> dict:
        """The metrics as a JSON-ready nested dict."""
        dt = self.dt or 0.0
        s = self.sums
        out: dict = {"samples": int(self.n), "duration": self.t_last + dt, "joints": {},
                     "cylinders": {}, "lyapunov": {}}
        for j, name in enumerate(self.joints):
            jd = {"rms_error": _rms(s.sq[j], self.n), "max_abs_error": float(s.maxabs[j]),
                  "phases": {}, "steady_state_error": {},
                  "reference_span": float(s.qd_max[j] - s.qd_min[j])
                  if s.qd_max[j] >= s.qd_min[j] else float("nan")}
            for i, (ph, *_r) in enumerate(self.phases):
                if s.ph_n[i]:
                    jd["phases"][ph] = {"rms_error": _rms(s.ph_sq[i, j], s.ph_n[i]),
                                        "max_abs_error": float(s.ph_max[i, j])}
            for ph, rows in self._tail.items():
                if rows:
                    tt = np.concatenate([r[0] for r in rows])
                    ee = np.concatenate([r[1][:, j] for r in rows])
                    sel = tt >= tt[-1] - STEADY_WINDOW + 0.5 * dt
                    jd["steady_state_error"][ph] = float(np.mean(ee[sel]))
            out["joints"][name] = jd
        for c, name in enumerate(self.cyls):
            out["cylinders"][name] = {
                "p_a_max": float(s.p_max[0, c]), "p_b_max": float(s.p_max[1, c]),
                "p_a_min": float(s.p_min[0, c]), "p_b_min": float(s.p_min[1, c]),
                "valve_saturation_time": float(s.sat[c] * dt),
                "deadzone_dwell_time": float(s.dwell[c] * dt),
            }
            if self.has_ff:
                out["cylinders"][name].update({
                    "friction_estimate_rms_error": _rms(s.ff_sq[c], self.n),
                    "friction_estimate_max_error": float(s.ff_max[c])})
        if self._V_tail:
            Vt = np.concatenate([r[1] for r in self._V_tail])
            tt = np.concatenate([r[0] for r in self._V_tail])
            sel = tt >= tt[-1] - STEADY_WINDOW + 0.5 * dt
            out["lyapunov"] = {"max": float(s.V_max[0]), "final": self.V_last,
                               "final_second_mean": float(np.mean(Vt[sel]))}
        return out


def _rms(sq: float, n: float) -> float:
    return float(math.sqrt(sq / n)) if n else float("nan")


def run_warnings(metrics: dict, events: dict, *, command_limit: float | None = None,
                 closed_loop: bool = True) -> list[dict]:
    """The physical findings of a run: what makes a run that ended "ok" not a good run.

    Each finding is ``{"code", "subject", "message", "value", "threshold", "unit"}``
    (one warning line of ``hydrocascade simulate``, and one entry of ``warnings`` in
    ``summary.json``); the value exceeds the threshold. The findings:

    * ``valve_saturated``: the valve command of a cylinder was at its limit for more than
      :data:`SATURATION_FRACTION` of the run (the valve fully open: the controller asked
      for more flow than the valve gives at this supply pressure);
    * ``end_stop``: a piston reached an end stop (any contact; the arm then rests on the
      cylinder's mechanical stop instead of being held by the oil);
    * ``cavitation``: a chamber pressure fell to the cavitation floor
      (``cylinder.cavitation_pressure``) in any sample, where the pressure model ends;
    * ``tracking_error`` (closed-loop controllers only): the RMS tracking error of a joint
      above :data:`TRACKING_FRACTION` of the distance its reference covers and above
      :data:`TRACKING_FLOOR` rad.

    The paper's experiment, with and without friction compensation, has none.
    """
    out: list[dict] = []
    duration = float(metrics.get("duration") or 0.0)
    limit = f" (|u| = {command_limit:g} V)" if command_limit is not None else ""
    for name, c in metrics.get("cylinders", {}).items():
        sat = c.get("valve_saturation_time")
        if duration > 0 and sat is not None and sat / duration > SATURATION_FRACTION:
            frac = sat / duration
            out.append({"code": "valve_saturated", "subject": name, "value": frac,
                        "threshold": SATURATION_FRACTION, "unit": "1",
                        "message": f"{name}: the valve command was at its limit{limit} "
                        f"for {100 * frac:.1f} % of the run (more than "
                        f"{100 * SATURATION_FRACTION:.0f} %): the valve was fully open, the "
                        "controller asked for more flow than it gives"})
    contacts = int(events.get("end_stop_contacts") or 0)
    at_stop = int(events.get("end_stop_samples") or 0)
    if contacts > 0 or at_stop > 0:
        speed = events.get("end_stop_max_speed")
        how = f", arriving at up to {speed:.3g} m/s" if speed else ""
        out.append({"code": "end_stop", "subject": "cylinders", "value": contacts,
                    "threshold": 0, "unit": "1",
                    "message": f"a piston reached an end stop {contacts} time(s){how}, and was "
                    f"at a stop in {at_stop} log sample(s): the arm rested on the mechanical "
                    "stop, not on the oil"})
    cav = int(events.get("cavitation_samples") or 0)
    if cav > 0:
        out.append({"code": "cavitation", "subject": "cylinders", "value": cav,
                    "threshold": 0, "unit": "1",
                    "message": f"a chamber pressure was at the cavitation floor "
                    f"(cylinder.cavitation_pressure) in {cav} log sample(s), where the "
                    "pressure model stops being valid"})
    if closed_loop:
        for name, j in metrics.get("joints", {}).items():
            rms, span = j.get("rms_error"), j.get("reference_span")
            if rms is None or not math.isfinite(rms):
                continue
            span = span if span is not None and math.isfinite(span) else 0.0
            bound = max(TRACKING_FRACTION * span, TRACKING_FLOOR)
            if rms > bound:
                out.append({"code": "tracking_error", "subject": name, "value": rms,
                            "threshold": bound, "unit": "rad",
                            "message": f"{name}: RMS tracking error {rms:.3g} rad, above "
                            f"{bound:.3g} rad (the larger of "
                            f"{100 * TRACKING_FRACTION:.0f} % of the reference's "
                            f"{span:.3g} rad travel and {TRACKING_FLOOR:g} rad): the arm did "
                            "not follow the reference"})
    return out


# ------------------------------------------------ statistics of a whole run (studies)
#: seconds at each end of a hold over which the friction estimate's start/end are averaged
HOLD_EDGE = 0.1


def hold_friction_stats(history: dict, phases, cylinder_names, t_end: float) -> dict:
    """The friction estimate (and the true friction) over each hold (hold, rest) of a run.

    For each window (the trajectory's phases named hold and rest, cut at the run's end)
    and cylinder: mean, min, max of f_f hat; its start and end (means over the first and
    last 0.1 s), change = end - start (> 0: it rises through the hold, as the paper's
    Fig. 8), the least-squares slope (N/s), and the true friction's mean and end and the
    estimate's bias at the end (end - true end).
    """
    out: dict = {}
    t = history["time"]
    if t.size == 0 or "f_friction_estimate" not in history["/controller/state"]:
        return out  # nothing run, or a controller without a friction estimate
    fh = history["/controller/state"]["f_friction_estimate"]
    ff = history["/cylinder/state"]["f_friction"]
    for name, t0, t1 in phases:
        if name not in ("hold", "rest"):
            continue
        t1 = min(t1, t_end)
        sel = (t >= t0) & (t < t1)
        if np.count_nonzero(sel) < 2:
            continue
        ts = t[sel]
        first = ts < ts[0] + HOLD_EDGE
        last = ts >= ts[-1] - HOLD_EDGE + 1e-12
        for c, cyl in enumerate(cylinder_names):
            e, f = fh[sel, c], ff[sel, c]
            key = f"ffhat.{name}.{cyl}."
            start, end = float(np.mean(e[first])), float(np.mean(e[last]))
            tc = ts - ts.mean()
            slope = float(np.dot(tc, e - e.mean()) / np.dot(tc, tc))
            out.update({key + "mean": float(np.mean(e)), key + "min": float(np.min(e)),
                        key + "max": float(np.max(e)), key + "start": start, key + "end": end,
                        key + "change": end - start, key + "slope": slope,
                        key + "true_mean": float(np.mean(f)),
                        key + "true_end": float(np.mean(f[last])),
                        key + "bias_end": end - float(np.mean(f[last]))})
    return out


def residual_stats(history: dict, joint_names, cylinder_names, window: float = 1.0) -> dict:
    """The residual set: the run's last ``window`` seconds.

    ``residual.max_abs_error``: max |q - q_d| (per joint and over all); ``residual.
    valve_command_std``: the standard deviation of the valve command (per cylinder and
    the largest), near 0 when the loop has come to rest, volts when it is in a limit cycle
    (the valve banging between the dead-zone edges or the command limits).
    """
    t = history["time"]
    if t.size == 0:
        return {}
    e = history["/arm/state"]["q_error"]
    sel = t >= t[-1] - window + 1e-12
    per = np.max(np.abs(e[sel]), axis=0)
    out = {f"residual.{j}.max_abs_error": float(per[i]) for i, j in enumerate(joint_names)}
    out["residual.max_abs_error"] = float(np.max(per)) if per.size else float("nan")
    u = history["/cylinder/state"]["valve_command"][sel]
    su = np.std(u, axis=0)
    out.update({f"residual.{c}.valve_command_std": float(su[i])
                for i, c in enumerate(cylinder_names)})
    out["residual.valve_command_std"] = float(np.max(su)) if su.size else float("nan")
    return out


def gain_stats(conditions) -> dict:
    """Eq. 19, Eq. 20, the exact N_2 block and LuGre passivity, one column each.

    ``conditions``: :func:`hydrocascade.gains.evaluate`'s, for every cylinder and
    direction. ``holds``: for all of them. Bounds: Eq. 19 is K_obs < bound (the smallest
    bound binds), Eq. 20 is K_D > bound (the largest binds).
    """
    out: dict = {}
    for short, name, agg in (("eq19", "Eq. 19", min), ("eq20", "Eq. 20", max),
                             ("n2", "N_2 block positive definite", None),
                             ("passivity", "LuGre passivity", None)):
        cs = [c for c in conditions if c.name == name]
        if not cs:
            continue
        out[f"gains.{short}.holds"] = all(c.holds for c in cs)
        if agg is not None:
            out[f"gains.{short}.bound"] = float(agg(c.bound for c in cs))
    return out


#: the log fields that :func:`hold_friction_stats`, :func:`residual_stats` and
#: :func:`activity_stats` read (a controller without a friction estimate has no
#: ``f_friction_estimate``: :class:`HistoryRecorder` keeps the fields a run has)
RUN_STATS_FIELDS = {"/arm/state": ("q_error",),
                    "/cylinder/state": ("f_friction", "valve_command", "opening", "p_a", "p_b"),
                    "/controller/state": ("f_friction_estimate",)}


class HistoryRecorder:
    """A recorder that keeps some fields of every block in memory (default
    :data:`RUN_STATS_FIELDS`): :meth:`history` is the history that
    ``Simulation.run(keep_history=True)`` gives, with only those fields, for a fraction
    of its copying."""

    def __init__(self, fields: dict[str, tuple[str, ...]] | None = None):
        self.fields = RUN_STATS_FIELDS if fields is None else fields
        self._time: list[np.ndarray] = []
        self._data: list[dict[str, dict[str, np.ndarray]]] = []

    def open(self, info) -> None:
        pass

    def write(self, block: LogBlock) -> None:
        self._time.append(block.time_ns.copy())
        self._data.append({t: {f: block.topics[t][f].copy() for f in fs
                               if f in block.topics.get(t, {})}
                           for t, fs in self.fields.items()})

    def close(self, status: str, reason: str | None = None) -> None:
        pass

    def history(self) -> dict:
        """``"time"`` (s) and topic -> field -> array, over every block written."""
        if not self._time:
            return {"time": np.zeros(0)}
        out: dict = {"time": np.concatenate(self._time) * 1e-9}
        for t, fs in self.fields.items():
            out[t] = {f: np.concatenate([d[t][f] for d in self._data]) for f in fs
                      if f in self._data[0][t]}
        return out


#: units of :func:`activity_stats`' values (``activity.*`` and per cylinder)
ACTIVITY_UNITS = {"supply_energy": "J", "valve_reversals": "1", "command_travel": "V/s"}


def activity_stats(history: dict, cfg, cylinder_names) -> dict:
    """What the valves did over a run, from its log (``history``: topic -> field -> array,
    and "time"), per cylinder and in total (``activity.*``):

    * ``supply_energy`` [J]: the hydraulic energy drawn from the supply, the sum over the
      log rows of p_s Q_s dt, Q_s the flow through the supply edge at the logged opening x
      and chamber pressures (P->A for x > 0, P->B for x < 0; negative when a chamber above
      supply pressure pushes oil back), :func:`hydrocascade.hydraulics.orifice_flow`;
    * ``valve_reversals`` [1]: how often the opening changed sign (+ to - or - to +,
      closed rows between them skipped): chatter, hunting, a limit cycle;
    * ``command_travel`` [V/s]: the mean rate of change of the valve command,
      sum |delta u| / duration (valve activity; wear and noise grow with it).

    Sampled at the log rate: at 1 kHz it resolves the command (held between controller
    samples) exactly and the energy to the row.
    """
    from ._blockstats import supply_flows
    from .actuators import DP_E, K_A, K_B, P_S, cylinder_table

    t = history.get("time")
    if t is None or t.size < 2:
        return {}
    cyl = history["/cylinder/state"]
    x, pa, pb, u = cyl["opening"], cyl["p_a"], cyl["p_b"], cyl["valve_command"]
    dt = float(np.median(np.diff(t)))
    duration = float(t[-1] - t[0]) + dt
    table = cylinder_table(cfg, list(cylinder_names))
    out: dict = {}
    totals = {"supply_energy": 0.0, "valve_reversals": 0, "command_travel": 0.0}
    for i, name in enumerate(cylinder_names):
        ps, ka, kb, dpe = (float(table[i, c]) for c in (P_S, K_A, K_B, DP_E))
        xi, pai, pbi = x[:, i], pa[:, i], pb[:, i]
        q = np.zeros(xi.shape[0])
        supply_flows(np.ascontiguousarray(xi), np.ascontiguousarray(pai),
                     np.ascontiguousarray(pbi), ps, ka, kb, dpe, q)
        energy = float(np.sum(ps * q) * dt)
        signs = np.sign(xi[xi != 0.0])
        reversals = int(np.count_nonzero(np.diff(signs))) if signs.size > 1 else 0
        travel = float(np.sum(np.abs(np.diff(u[:, i]))) / duration)
        out[f"cylinders.{name}.supply_energy"] = energy
        out[f"cylinders.{name}.valve_reversals"] = reversals
        out[f"cylinders.{name}.command_travel"] = travel
        totals["supply_energy"] += energy
        totals["valve_reversals"] += reversals
        totals["command_travel"] += travel
    out.update({f"activity.{k}": v for k, v in totals.items()})
    return out
