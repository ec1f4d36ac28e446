r"""LuGre friction with Dupont elasto-plastic stiction, one cylinder at a time.

Model (paper Eq. 6-8; Canudas de Wit et al. 1995; Dupont et al. 2000), SI
units, per cylinder, with v = dy/dt [m/s] the piston velocity and z [m] the
mean bristle (asperity) deflection::

    f_f     = sigma0 z + sigma1 dz/dt + sigma2 v                     [N]   (Eq. 6)
    dz/dt   = v - A(z, v) z                                          [m/s] (Eq. 7)
    A(z, v) = alpha(z, v) sigma0 |v| / g_ss(v)  >= 0                 [1/s] (Eq. 8)
    g_ss(v) = F_c + (F_s - F_c) exp(-(v / v_s)^2)                    [N]
    z_ss(v) = g_ss(v) / sigma0                                       [m]

Dupont's stiction function alpha(z, v) in [0, 1] (dimensionless)::

    alpha = 0                                  if sign(v) != sign(z)  (v == 0 or z == 0 included)
    alpha = 0                                  if |z| <= z_ba
    alpha = 1                                  if |z| >= z_ss(v)
    alpha = 0.5 sin(pi (|z| - (z_ss + z_ba)/2) / (z_ss - z_ba)) + 0.5   in between

so below the break-away deflection z_ba the contact is purely elastic
(dz/dt = v: no creep under forces below sigma0 z_ba), and plain LuGre is
alpha == 1 (``lugre_plain_step``). The rig sets z_ba = breakaway_ratio F_c / sigma0
(``breakaway_deflection``).

Parameters (sigma0 [N/m], sigma1 [N s/m], sigma2 [N s/m], F_c [N], F_s [N],
v_s [m/s], z_ba [m]) depend on the direction of motion: the "+" set for
v >= 0, the "-" set for v < 0 (``select_direction``). The scalar kernels take
the parameters of the direction already chosen.

Time stepping (``bristle_step``): over a step of length dt the velocity, the
drive and alpha are frozen at their values at the start of the step, which
makes Eq. 7 linear, dz/dt = d - a z, with the exact solution::

    z(t + dt) = z + (d - a z) phi,   phi = (1 - exp(-a dt)) / a   (phi = dt when a dt < 1e-12)

This is unconditionally stable (|z| is carried monotonically towards d / a).
Freezing alpha < 1 makes the step run faster than the true flow, so for a
long step it could cross the equilibrium z* of the true scalar flow
(alpha(z*) sigma0 speed / g z* = d; for the plant z* = sign(v) z_ss). The
exact solution of an autonomous scalar ODE never crosses an equilibrium, so
when the frozen step would, it ends at the equilibrium instead (found in
closed form when alpha(z*) = 1, else by bisection on the crossed interval).
Hence a step never overshoots z_ss, for any dt >= 0.

The friction force over a step is reported with the step-mean dz/dt,
(z_new - z) / dt, so that sigma1 acts on the deflection actually travelled.
Eq. 6 (and Eq. 11) is evaluated in one place, ``friction_force``.

Observer (paper Eq. 11-13, A1)::

    f_hat      = sigma0 z_hat + sigma1 dz_hat/dt + sigma2 v                 [N]   (Eq. 11)
    dz_hat/dt  = v - A_hat z_hat - K_obs Jbar s0                            [m/s] (Eq. 12)
    A_hat      = alpha(z_hat, v) sigma0 m(v) v / g_ss(v)  >= 0             [1/s] (Eq. 13)
    m(v)       = 2/pi atan(k_v v)                                            (Eq. A1)

stepped like the plant with drive d = v - K_obs Jbar s0 and speed m(v) v.

Passivity (Barabanov and Ortega 2000): sigma1 <= sigma2 F_c / (F_s - F_c).

Pressure dependence (paper 2.3, 3.4; off by default in the project): with
s = ``pressure_scale(p_mean, p_ref, k)``, the parameters become sigma0 s, sigma1 s,
F_c s and F_s + (s F_c - F_c) (``pressure_scaled``; the Stribeck excess F_s - F_c is
kept). z_ba is
left unchanged: the rig's rule z_ba = 0.5 F_c / sigma0 is invariant under the
scaling. ``FrictionParams.with_pressure_scale`` applies it to a parameter set.

Every scalar kernel is compiled with numba (``hydrocascade._jit.jit``) and
takes and returns plain floats, so it can be called from other compiled
kernels; ``kernel.py_func`` is the same source as plain Python. The
vectorised functions at the end loop over those kernels, so they give the
same numbers bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from hydrocascade._jit import jit

__all__ = [
    "FrictionParams",
    "breakaway_deflection",
    "bristle_rate",
    "bristle_step",
    "bristle_step_midpoint",
    "dupont_alpha",
    "friction_force",
    "g_ss",
    "lugre_plain_step",
    "lugre_step",
    "observer_step",
    "passivity_margin",
    "pressure_scale",
    "pressure_scaled",
    "select_direction",
    "smooth_sign",
    "steady_state_force",
    "steady_state_force_scalar",
    "step",
]

# a dt below which phi = dt is used instead of -expm1(-a dt)/a (relative error a dt / 2)
_SMALL_ADT = 1e-12
_BISECT_MAX = 200


# ----------------------------------------------------------------------------------------------
# scalar kernels
# ----------------------------------------------------------------------------------------------


@jit
def g_ss(v, F_c, F_s, v_s):
    """Steady-state (Stribeck) friction magnitude [N].

    g_ss(v) = F_c + (F_s - F_c) exp(-(v / v_s)^2), with v [m/s], F_c, F_s [N], v_s [m/s].
    """
    r = v / v_s
    return F_c + (F_s - F_c) * math.exp(-(r * r))


@jit
def select_direction(v):
    """Row of the direction-dependent parameter set for velocity v [m/s].

    0 ("+" set) for v >= 0, 1 ("-" set) for v < 0.
    """
    if v < 0.0:
        return 1
    return 0


@jit
def friction_force(z, dz, dt, v, sigma0, sigma1, sigma2):
    """Eq. 6 (Eq. 11 for the observer): f = sigma0 z + sigma1 dz/dt + sigma2 v [N].

    z: bristle deflection [m]; dz/dt given as the quotient dz / dt: the deflection dz [m]
    travelled over a step of dt [s] (the step-mean rate), or the rate itself [m/s] with
    dt = 1.0 (dividing by 1 is exact); v: velocity [m/s]; sigma0 [N/m], sigma1, sigma2
    [N s/m] of v's direction. Evaluated left to right as
    (sigma0 z + (sigma1 dz) / dt) + sigma2 v, the order every caller relies on.
    """
    return sigma0 * z + sigma1 * dz / dt + sigma2 * v


def breakaway_deflection(ratio, F_c, sigma0):
    """Dupont's break-away deflection z_ba = ratio F_c / sigma0 [m] (floats or arrays).

    ratio: dimensionless, 0 <= ratio < 1 (the rig's 0.5); F_c: Coulomb force [N]; sigma0:
    bristle stiffness [N/m]. Evaluated as (ratio F_c) / sigma0.
    """
    return ratio * F_c / sigma0


@jit
def dupont_alpha(z, v, z_ba, z_ss):
    """Dupont et al. (2000) stiction function alpha(z, v), dimensionless in [0, 1].

    z: bristle deflection [m]; v: velocity [m/s]; z_ba: break-away deflection [m];
    z_ss = g_ss(v) / sigma0 > 0 [m].

    0 if sign(v) != sign(z) (v == 0 or z == 0 counts as different);
    0 if |z| <= z_ba; 1 if |z| >= z_ss;
    0.5 sin(pi (|z| - (z_ss + z_ba)/2) / (z_ss - z_ba)) + 0.5 in between.
    If z_ss <= z_ba the band is empty: a step, 1 for |z| >= z_ss, else 0.
    z_ba < 0 stands for plain LuGre (no stiction band): alpha = 1.
    """
    if z_ba < 0.0:
        return 1.0
    if v > 0.0:
        if not z > 0.0:
            return 0.0
        u = z
    elif v < 0.0:
        if not z < 0.0:
            return 0.0
        u = -z
    else:
        return 0.0
    if z_ss <= z_ba:
        if u >= z_ss:
            return 1.0
        return 0.0
    if u <= z_ba:
        return 0.0
    if u >= z_ss:
        return 1.0
    return 0.5 * math.sin(math.pi * (u - 0.5 * (z_ss + z_ba)) / (z_ss - z_ba)) + 0.5


@jit
def smooth_sign(v, k_v):
    """Smooth sign function m(v) = 2/pi atan(k_v v) (paper Eq. A1), dimensionless.

    v [m/s], k_v [s/m]; m(v) v >= 0 for k_v >= 0.
    """
    return 2.0 / math.pi * math.atan(k_v * v)


@jit
def _exp_relax(z, drive, a, dt):
    """Exact solution of dz/dt = drive - a z over dt for constant drive [m/s] and a >= 0 [1/s]."""
    x = a * dt
    if x < _SMALL_ADT:
        phi = dt
    else:
        phi = -math.expm1(-x) / a
    return z + (drive - a * z) * phi


@jit
def _settle(z0, z1, drive, v, k, z_ba, z_ss, rising):
    """Equilibrium of dz/dt = drive - alpha(z, v) k z bracketed by [z0, z1] (flow crossed).

    rising: the rate at z0 is positive. Returns the closed form drive / k when it lies in the
    bracket with alpha = 1 there, else bisects and returns the end on z0's side.
    """
    zc = drive / k
    lo_b = min(z0, z1)
    hi_b = max(z0, z1)
    if zc >= lo_b and zc <= hi_b and dupont_alpha(zc, v, z_ba, z_ss) == 1.0:
        return zc
    lo = z0
    hi = z1
    for _ in range(_BISECT_MAX):
        mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:
            break
        r = drive - dupont_alpha(mid, v, z_ba, z_ss) * k * mid
        if r == 0.0:
            return mid
        if (r > 0.0) == rising:
            lo = mid
        else:
            hi = mid
    return lo


@jit
def bristle_rate(z, drive, v, speed, sigma0, g, z_ba):
    """Instantaneous bristle rate dz/dt = drive - a z [m/s].

    a = dupont_alpha(z, v, z_ba, g / sigma0) sigma0 speed / g [1/s]; z [m], drive [m/s],
    v [m/s] (sign used by alpha), speed >= 0 [m/s], sigma0 [N/m], g > 0 [N], z_ba [m].
    """
    a = dupont_alpha(z, v, z_ba, g / sigma0) * sigma0 * speed / g
    return drive - a * z


@jit
def bristle_step(z, drive, v, speed, dt, sigma0, g, z_ba):
    """Advance dz/dt = drive - a z over dt [s]; returns z_new [m].

    a = dupont_alpha(z, v, z_ba, g / sigma0) sigma0 speed / g >= 0 [1/s] (speed >= 0 [m/s],
    g > 0 [N], sigma0 [N/m]), alpha frozen at the start of the step, exact exponential
    solution z_new = z + (drive - a z) phi, phi = -expm1(-a dt) / a (phi = dt for
    a dt < 1e-12). If this frozen-alpha step would cross the equilibrium of the true flow
    (where drive = alpha(z) sigma0 speed / g z), it ends at that equilibrium instead, as the
    exact flow would approach it without crossing. Stable for any dt >= 0; never overshoots
    z_ss = g / sigma0 for the plant (drive = v, speed = |v|).
    """
    z_ss = g / sigma0
    k = sigma0 * speed / g
    a = dupont_alpha(z, v, z_ba, z_ss) * k
    z_new = _exp_relax(z, drive, a, dt)
    if k > 0.0:
        r0 = drive - a * z
        r1 = drive - dupont_alpha(z_new, v, z_ba, z_ss) * k * z_new
        if (r0 > 0.0 and r1 < 0.0) or (r0 < 0.0 and r1 > 0.0):
            z_new = _settle(z, z_new, drive, v, k, z_ba, z_ss, r0 > 0.0)
    return z_new


@jit
def bristle_step_midpoint(z, drive, v, speed, dt, sigma0, g, z_ba):
    """Advance dz/dt = drive - a(z) z over dt [s] to second order; returns z_new [m].

    As :func:`bristle_step`, but alpha is taken at the midpoint: a first step of dt / 2
    with alpha frozen at z gives z_half, and the step over dt is the exact exponential
    with a = alpha(z_half) sigma0 speed / g (explicit midpoint on alpha, exact on the
    linear part). Where alpha does not change over the step (stuck: 0; sliding: 1) this
    is :func:`bristle_step` exactly; across the stiction band it is second order where
    the frozen-alpha step is first order. Like it, it never crosses the equilibrium of the
    true flow (it ends there instead), for any dt >= 0.
    """
    z_ss = g / sigma0
    k = sigma0 * speed / g
    if k <= 0.0:
        return z + drive * dt
    a0 = dupont_alpha(z, v, z_ba, z_ss)
    z_half = _exp_relax(z, drive, a0 * k, 0.5 * dt)
    z_new = _exp_relax(z, drive, dupont_alpha(z_half, v, z_ba, z_ss) * k, dt)
    r0 = drive - a0 * k * z
    r1 = drive - dupont_alpha(z_new, v, z_ba, z_ss) * k * z_new
    if (r0 > 0.0 and r1 < 0.0) or (r0 < 0.0 and r1 > 0.0):
        z_new = _settle(z, z_new, drive, v, k, z_ba, z_ss, r0 > 0.0)
    return z_new


@jit
def lugre_step(z, v, dt, sigma0, sigma1, sigma2, F_c, F_s, v_s, z_ba):
    """Plant friction over one step of dt [s] with the velocity v [m/s] held.

    Returns (z_new [m], f [N]) with g = g_ss(v, F_c, F_s, v_s),
    z_new = bristle_step(z, v, v, |v|, dt, sigma0, g, z_ba) and
    f = sigma0 z_new + sigma1 (z_new - z) / dt + sigma2 v (step-mean dz/dt; for dt == 0 the
    instantaneous dz/dt = v - a z). Pass the parameters of the direction of v
    (``select_direction``): sigma0 [N/m], sigma1, sigma2 [N s/m], F_c, F_s [N], v_s [m/s],
    z_ba [m].
    """
    g = g_ss(v, F_c, F_s, v_s)
    speed = abs(v)
    z_new = bristle_step(z, v, v, speed, dt, sigma0, g, z_ba)
    if dt > 0.0:
        zdot = (z_new - z) / dt
    else:
        zdot = bristle_rate(z, v, v, speed, sigma0, g, z_ba)
    return z_new, friction_force(z_new, zdot, 1.0, v, sigma0, sigma1, sigma2)


@jit
def lugre_plain_step(z, v, dt, sigma0, sigma1, sigma2, F_c, F_s, v_s):
    """Plain LuGre (Canudas de Wit et al. 1995, alpha == 1) over one step of dt [s], v held.

    dz/dt = v - sigma0 |v| / g_ss(v) z, stepped exactly (linear for constant v); returns
    (z_new [m], f [N]), f = sigma0 z_new + sigma1 (z_new - z) / dt + sigma2 v (instantaneous
    dz/dt for dt == 0). Units as ``lugre_step``.
    """
    g = g_ss(v, F_c, F_s, v_s)
    a = sigma0 * abs(v) / g
    z_new = _exp_relax(z, v, a, dt)
    if dt > 0.0:
        zdot = (z_new - z) / dt
    else:
        zdot = v - a * z
    return z_new, friction_force(z_new, zdot, 1.0, v, sigma0, sigma1, sigma2)


@jit
def observer_step(z_hat, v, correction, dt, sigma0, sigma1, sigma2, F_c, F_s, v_s, z_ba, k_v):
    """Friction observer (paper Eq. 11-13) over one step of dt [s], measured v [m/s] held.

    dz_hat/dt = v - A_hat z_hat - correction, A_hat = alpha(z_hat, v) sigma0 m(v) v / g_ss(v),
    m(v) = 2/pi atan(k_v v) [k_v in s/m]; correction = K_obs Jbar s0 [m/s] from the caller.
    Stepped as ``bristle_step`` with drive = v - correction and speed = m(v) v >= 0.
    Returns (z_hat_new [m], f_hat [N]),
    f_hat = sigma0 z_hat_new + sigma1 (z_hat_new - z_hat) / dt + sigma2 v (instantaneous
    dz_hat/dt for dt == 0). Other units as ``lugre_step``.
    """
    g = g_ss(v, F_c, F_s, v_s)
    speed = smooth_sign(v, k_v) * v
    drive = v - correction
    z_new = bristle_step(z_hat, drive, v, speed, dt, sigma0, g, z_ba)
    if dt > 0.0:
        zdot = (z_new - z_hat) / dt
    else:
        zdot = bristle_rate(z_hat, drive, v, speed, sigma0, g, z_ba)
    return z_new, friction_force(z_new, zdot, 1.0, v, sigma0, sigma1, sigma2)


@jit
def steady_state_force_scalar(v, sigma2, F_c, F_s, v_s):
    """Steady-state friction force at constant v [m/s]: g_ss(v) sign(v) + sigma2 v [N].

    sign(0) = 0 (at rest the force is anywhere in [-F_s, F_s]). Parameters of v's direction.
    """
    if v > 0.0:
        sgn = 1.0
    elif v < 0.0:
        sgn = -1.0
    else:
        sgn = 0.0
    return g_ss(v, F_c, F_s, v_s) * sgn + sigma2 * v


@jit
def pressure_scale(p_mean, p_ref, k):
    """Pressure factor s = max(1 + k (p_mean - p_ref), 0.05), dimensionless (NaN propagates).

    p_mean, p_ref [Pa], k [1/Pa]. The caller uses sigma0 s, sigma1 s, F_c s and
    F_s + (s - 1) F_c (paper 2.3, 3.4; off by default: k = 0 gives s = 1).
    """
    s = 1.0 + k * (p_mean - p_ref)
    if s < 0.05:
        return 0.05
    return s


@jit
def pressure_scaled(sigma0, sigma1, F_c, F_s, s_sigma0, s_sigma1, s_F_c):
    """One direction's parameters at the pressure factors from ``pressure_scale``.

    Returns (sigma0 s_sigma0 [N/m], sigma1 s_sigma1 [N s/m], F_c s_F_c [N],
    F_s + (F_c s_F_c - F_c) [N]): F_s moves with F_c, so the Stribeck excess F_s - F_c is
    kept. The factors are dimensionless (paper 2.3, 3.4); v_s, sigma2 and z_ba do not
    scale.
    """
    fc = F_c * s_F_c
    return sigma0 * s_sigma0, sigma1 * s_sigma1, fc, F_s + (fc - F_c)


# ----------------------------------------------------------------------------------------------
# vectorised API
# ----------------------------------------------------------------------------------------------

_FIELDS = ("sigma0", "sigma1", "sigma2", "F_c", "F_s", "v_s", "z_ba")


class FrictionParams(NamedTuple):
    """Direction-dependent LuGre/Dupont parameters of n cylinders.

    Each field is a float64 array of shape (2, n): row 0 the "+" set (dy/dt >= 0), row 1 the
    "-" set (dy/dt < 0); column i is cylinder i.

    sigma0: bristle stiffness [N/m]; sigma1: bristle damping [N s/m]; sigma2: viscous
    coefficient [N s/m]; F_c: Coulomb force [N]; F_s: static force [N]; v_s: Stribeck
    velocity [m/s]; z_ba: break-away deflection [m] (0 <= z_ba < F_c / sigma0 in practice).
    """

    sigma0: np.ndarray
    sigma1: np.ndarray
    sigma2: np.ndarray
    F_c: np.ndarray
    F_s: np.ndarray
    v_s: np.ndarray
    z_ba: np.ndarray

    @classmethod
    def from_sets(cls, plus: Mapping, minus: Mapping, n: int = 1) -> FrictionParams:
        """Build from the "+" and "-" sets, dicts keyed by the field names.

        Values are floats (the same for all n cylinders) or sequences of length n. If
        ``z_ba`` is missing it defaults to the rig's rule 0.5 F_c / sigma0. Unknown keys
        raise ValueError; the result is checked with ``validate``.
        """
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        rows = []
        for name, d in (("plus", plus), ("minus", minus)):
            unknown = sorted(set(d) - set(_FIELDS))
            if unknown:
                raise ValueError(f"{name} set: unknown keys {unknown}; allowed {list(_FIELDS)}")
            missing = [f for f in _FIELDS if f != "z_ba" and f not in d]
            if missing:
                raise ValueError(f"{name} set: missing keys {missing}")
            row = {}
            for f in _FIELDS:
                if f == "z_ba" and f not in d:
                    val = breakaway_deflection(0.5, np.asarray(d["F_c"], float),
                                               np.asarray(d["sigma0"], float))
                else:
                    val = np.asarray(d[f], dtype=np.float64)
                try:
                    row[f] = np.broadcast_to(val, (n,)).astype(np.float64)
                except ValueError:
                    raise ValueError(
                        f"{name} set: {f} has shape {np.shape(val)}, expected a float or ({n},)"
                    ) from None
            rows.append(row)
        p = cls(**{f: np.ascontiguousarray(np.stack([rows[0][f], rows[1][f]])) for f in _FIELDS})
        p.validate()
        return p

    @property
    def n(self) -> int:
        """Number of cylinders."""
        return int(np.shape(self.sigma0)[1])

    def validate(self) -> None:
        """Raise ValueError unless shapes are (2, n) and values physical.

        sigma0, F_c, v_s > 0; sigma1, sigma2, z_ba >= 0; F_s >= F_c; all finite.
        """
        shape = np.shape(self.sigma0)
        if len(shape) != 2 or shape[0] != 2:
            raise ValueError(f"parameter arrays must have shape (2, n), got {shape}")
        for f in _FIELDS:
            a = np.asarray(getattr(self, f))
            if a.shape != shape:
                raise ValueError(f"{f} has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{f} must be finite, got {a.tolist()}")
        for f in ("sigma0", "F_c", "v_s"):
            a = np.asarray(getattr(self, f))
            if np.any(a <= 0):
                raise ValueError(f"{f} must be > 0, got {a.tolist()}")
        for f in ("sigma1", "sigma2", "z_ba"):
            a = np.asarray(getattr(self, f))
            if np.any(a < 0):
                raise ValueError(f"{f} must be >= 0, got {a.tolist()}")
        if np.any(np.asarray(self.F_s) < np.asarray(self.F_c)):
            raise ValueError(
                f"F_s must be >= F_c, got F_s={np.asarray(self.F_s).tolist()}, "
                f"F_c={np.asarray(self.F_c).tolist()}"
            )

    def with_pressure_scale(self, scale) -> FrictionParams:
        """Parameters at pressure factor ``scale`` (float or (n,) from ``pressure_scale``).

        sigma0, sigma1, F_c times scale; F_s shifted by F_c scale - F_c; the rest unchanged
        (:func:`pressure_scaled` on every entry).
        """
        s = np.ascontiguousarray(np.broadcast_to(np.asarray(scale, dtype=np.float64), (self.n,)))
        s0, s1, fc, fs = (np.array(getattr(self, f), dtype=np.float64)
                          for f in ("sigma0", "sigma1", "F_c", "F_s"))
        _pressure_scaled_rows(s0, s1, fc, fs, s)
        return self._replace(sigma0=s0, sigma1=s1, F_c=fc, F_s=fs)


@jit
def _steady_state_rows(v, sigma2, F_c, F_s, v_s, out):
    k, n = v.shape
    for r in range(k):
        for i in range(n):
            d = select_direction(v[r, i])
            out[r, i] = steady_state_force_scalar(
                v[r, i], sigma2[d, i], F_c[d, i], F_s[d, i], v_s[d, i]
            )


@jit
def _pressure_scaled_rows(sigma0, sigma1, F_c, F_s, s):
    """:func:`pressure_scaled` in place on (2, n) parameter rows, factor s[i] for cylinder i."""
    for r in range(sigma0.shape[0]):
        for i in range(sigma0.shape[1]):
            sigma0[r, i], sigma1[r, i], F_c[r, i], F_s[r, i] = pressure_scaled(
                sigma0[r, i], sigma1[r, i], F_c[r, i], F_s[r, i], s[i], s[i], s[i])


@jit
def _step_rows(z, v, dt, sigma0, sigma1, sigma2, F_c, F_s, v_s, z_ba, z_out, f_out):
    n = z.shape[0]
    for i in range(n):
        d = select_direction(v[i])
        zn, f = lugre_step(
            z[i], v[i], dt, sigma0[d, i], sigma1[d, i], sigma2[d, i], F_c[d, i], F_s[d, i],
            v_s[d, i], z_ba[d, i],
        )
        z_out[i] = zn
        f_out[i] = f


def _arrays(params: FrictionParams):
    return tuple(np.ascontiguousarray(getattr(params, f), dtype=np.float64) for f in _FIELDS)


def steady_state_force(v, params: FrictionParams) -> np.ndarray:
    """Steady-state friction map g_ss(v) sign(v) + sigma2 v [N] per cylinder.

    v [m/s]: shape (n,) (one velocity per cylinder) or anything broadcastable to (k, n), e.g.
    ``np.linspace(-0.05, 0.05, 201)[:, None]`` for a map. The parameter set of each entry is
    chosen by its sign. Returns an array of the broadcast shape.
    """
    n = params.n
    v = np.asarray(v, dtype=np.float64)
    try:
        shape = np.broadcast_shapes(v.shape, (n,))
    except ValueError:
        raise ValueError(f"v of shape {v.shape} does not broadcast to (..., {n})") from None
    if len(shape) > 2:
        raise ValueError(f"v must broadcast to (n,) or (k, n), got shape {shape}")
    v2 = np.ascontiguousarray(np.broadcast_to(v, shape).reshape(-1, n))
    out = np.empty_like(v2)
    _, _, sigma2, F_c, F_s, v_s, _ = _arrays(params)
    _steady_state_rows(v2, sigma2, F_c, F_s, v_s, out)
    return out.reshape(shape)


def step(z, v, dt: float, params: FrictionParams):
    """Vectorised ``lugre_step`` over n cylinders.

    z [m], v [m/s]: arrays of shape (n,); dt [s] >= 0. Each cylinder uses the parameter row of
    the sign of its v. Returns (z_new [m], f [N]), arrays of shape (n,).
    """
    n = params.n
    z = np.ascontiguousarray(np.broadcast_to(np.asarray(z, dtype=np.float64), (n,)))
    v = np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)))
    dt = float(dt)
    if not dt >= 0.0:
        raise ValueError(f"dt must be >= 0, got {dt}")
    z_out = np.empty(n)
    f_out = np.empty(n)
    _step_rows(z, v, dt, *_arrays(params), z_out, f_out)
    return z_out, f_out


def passivity_margin(params: FrictionParams) -> np.ndarray:
    """Barabanov-Ortega passivity margin sigma2 F_c / (F_s - F_c) - sigma1 [N s/m], (2, n).

    The condition sigma1 <= sigma2 F_c / (F_s - F_c) holds where the margin is >= 0 (+inf
    where F_s <= F_c: no Stribeck drop, no limit on sigma1).
    """
    s1, s2, F_c, F_s = (
        np.asarray(getattr(params, f), dtype=np.float64) for f in ("sigma1", "sigma2", "F_c", "F_s")
    )
    drop = F_s - F_c
    with np.errstate(divide="ignore", invalid="ignore"):
        m = s2 * F_c / drop - s1
    return np.where(drop > 0.0, m, np.inf)
