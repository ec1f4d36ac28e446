r"""Valve and cylinder chambers: orifice flows, pressure dynamics, f_q and g_u.

SI units throughout, pressures gauge (tank = 0 Pa). One cylinder is driven by
one 4/3 proportional valve (``docs/rig.md``, sections "Cylinders" and "Valve").

Valve
-----
Spool lag (first order, time constant ``tau`` in s, command ``u`` in V held
over ``dt``; exact)::

    u_s(t + dt) = u_s + (u - u_s) (1 - exp(-dt / tau))

Dead zone (overlapped spool; spool voltage ``u_s`` -> normalised opening
``x`` in [-1, 1]; rig: u_lo = -0.9 V, u_hi = 1.1 V, u_max = 10 V)::

    x = (u_s - u_hi) / (u_max - u_hi)      u_s > u_hi
    x = (u_s - u_lo) / (u_max + u_lo)      u_s < u_lo
    x = 0                                  u_lo <= u_s <= u_hi

clipped to [-1, 1]. The controller's inverse maps a wanted opening back to
a command: u = u_hi + x (u_max - u_hi) for x > 0, u_lo + x (u_max + u_lo) for
x < 0 and the band centre (u_lo + u_hi) / 2 for x = 0.

Orifice flows, with the regularised root (``dp_e`` > 0 in Pa)::

    R(dp)  = dp / (dp^2 + dp_e^2)^(1/4)      ~ sign(dp) sqrt(|dp|), |dp| >> dp_e
    R'(dp) = (dp^2 / 2 + dp_e^2) / (dp^2 + dp_e^2)^(5/4)  > 0

    x >= 0:  Q_a = k_a x R(p_s - p_a),   Q_b = k_b x R(p_b - p_r)
    x <  0:  Q_a = k_a x R(p_a - p_r),   Q_b = k_b x R(p_s - p_b)

``Q_a`` is the flow INTO chamber a (cap side), ``Q_b`` the flow OUT of chamber
b (rod side), both m^3/s; ``k_a``, ``k_b`` in m^3/(s sqrt(Pa)). The edges open for
a sign of x are :func:`open_edge_drops`, one edge's flow k x R(dp) is
:func:`orifice_flow`; the flows, the pressure step and the gain G all use them.

Cylinder
--------
Stroke ``y`` in [0, stroke] m (y = 0 fully retracted), areas ``A_a``, ``A_b``
(m^2), dead volumes ``V_a0``, ``V_b0`` (m^3), effective bulk modulus ``beta``
(Pa), cross-piston leakage ``C_li`` (m^3/(s Pa))::

    V_a = V_a0 + A_a y,         V_b = V_b0 + A_b (stroke - y)     (chamber_volumes)
    dp_a/dt = beta / V_a (Q_a - A_a ydot - C_li (p_a - p_b))
    dp_b/dt = beta / V_b (A_b ydot - Q_b + C_li (p_a - p_b))
    f_H = A_a p_a - A_b p_b

Differentiating f_H along the pressure ODEs gives exactly
``df_H/dt = f_q + g_u`` (the paper's Eq. 5 writes f_H where it means its
time derivative)::

    f_q = -beta ydot (A_a^2 / V_a + A_b^2 / V_b)
          - beta C_li (p_a - p_b) (A_a / V_a + A_b / V_b)
    g_u = beta (A_a Q_a / V_a + A_b Q_b / V_b) = x G(sign x)
    G_+ = beta (A_a k_a R(p_s - p_a) / V_a + A_b k_b R(p_b - p_r) / V_b)
    G_- = beta (A_a k_a R(p_a - p_r) / V_a + A_b k_b R(p_s - p_b) / V_b)

The paper says f_q depends on the motion only; with cross-piston leakage it
also depends on the chamber pressures (the ``C_li`` term). The controller
(Eq. 18) inverts g_u branch by branch: the sign of the wanted g_u is the sign
of x, and x = g_u / G on that side.

Time stepping
-------------
:func:`pressure_step` advances both chambers by one linearly implicit
(Rosenbrock-Euler) step with the diagonal of the Jacobian, ``y`` and ``ydot``
held::

    p_new = p + dt rate / (1 + dt J),   J = beta / V (k |x| R'(dp_edge) + C_li) >= 0

then clamps both pressures to the cavitation floor ``p_min`` (rig -0.95e5 Pa).
``|p - p_eq|`` of a chamber filled or drained through an open edge never
grows, for any dt; for dt below about ``sqrt(dp_e) / (0.2675 beta k |x| / V)``
(1.9e-4 s for the rig's cap side at y = 0, full opening) it never overshoots
the pressure it tends to either. Larger steps ring around it with shrinking
amplitude.

Layout
------
The scalar kernels (plain floats in, a float or a tuple of floats out, only
the ``math`` module) are compiled with :func:`hydrocascade._jit.jit` and can be
called from other numba code; each equation above is typed out in exactly one
of them. The two vectorised functions at the end (:func:`pressure_derivatives`,
:func:`force_rate_terms`) take arrays over cylinders and the parameter tuples
:class:`CylinderParams` and :class:`ValveParams`, and apply the same kernels
element by element.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hydrocascade._jit import jit

__all__ = [
    "G_FLOOR",
    "CylinderParams",
    "ValveParams",
    "chamber_volumes",
    "dead_zone",
    "dead_zone_inverse",
    "equilibrium_pressure",
    "f_q",
    "force_rate_terms",
    "g_u",
    "g_u_gain",
    "g_u_inverse",
    "hydraulic_force",
    "lag_decays",
    "leakage_step",
    "leakage_step_transfer",
    "leakage_transfer",
    "mean_opening",
    "mean_opening_decay",
    "open_edge_drops",
    "orifice_flow",
    "pressure_derivatives",
    "pressure_rates",
    "pressure_step",
    "pressure_step_exponential",
    "rates_and_jacobian",
    "regularised_root",
    "regularised_root_slope",
    "spool_step",
    "spool_over_step",
    "spool_step_decay",
    "valve_flows",
]

#: Smallest gain G (N/s per unit opening) that :func:`g_u_inverse` divides by.
#: A chamber at or beyond the pressure its open edge feeds from makes G <= 0;
#: flooring it keeps x finite (it then saturates at +-1 in the wanted
#: direction). The rig's G is of order 1e6 N/s, so the floor never acts in
#: normal operation.
G_FLOOR = 1e-6


# ---------------------------------------------------------------------------
# scalar kernels
# ---------------------------------------------------------------------------


@jit
def regularised_root(dp, dp_e):
    """Regularised orifice root R(dp) = dp / (dp^2 + dp_e^2)^(1/4).

    dp, dp_e in Pa (dp_e >= 0; 0: the plain root sign(dp) sqrt(|dp|)), result in
    sqrt(Pa). Odd in dp, smooth for dp_e > 0, and
    ~ sign(dp) sqrt(|dp|) for |dp| >> dp_e (relative error
    1 - (1 + (dp_e/dp)^2)^(-1/4) ~ (dp_e/dp)^2 / 4).
    """
    if dp == 0.0:
        return 0.0
    s = dp * dp + dp_e * dp_e
    return dp / math.sqrt(math.sqrt(s))


@jit
def regularised_root_slope(dp, dp_e):
    """dR/d(dp) = (dp^2/2 + dp_e^2) / (dp^2 + dp_e^2)^(5/4), in 1/sqrt(Pa); > 0.

    Equals 1 / sqrt(dp_e) at dp = 0 and ~ 1 / (2 sqrt(|dp|)) for |dp| >> dp_e. Without
    regularisation (dp_e = 0, the plain root) the slope at dp = 0 is unbounded; it is
    capped there at 1 / sqrt(1 Pa) (it only sets the implicit pressure step's damping).
    """
    d2 = dp * dp
    e2 = dp_e * dp_e
    s = d2 + e2
    if s == 0.0:
        return 1.0
    return (0.5 * d2 + e2) / (s * math.sqrt(math.sqrt(s)))


@jit
def dead_zone(u_s, u_lo, u_hi, u_max):
    """Normalised valve opening x in [-1, 1] from the spool voltage u_s (V).

    x = (u_s - u_hi)/(u_max - u_hi) for u_s > u_hi, (u_s - u_lo)/(u_max + u_lo)
    for u_s < u_lo (u_lo < 0 < u_hi < u_max), 0 in the band [u_lo, u_hi];
    clipped to [-1, 1]. Continuous and non-decreasing; |x| = 1 at |u_s| >= u_max.
    """
    if u_s > u_hi:
        x = (u_s - u_hi) / (u_max - u_hi)
    elif u_s < u_lo:
        x = (u_s - u_lo) / (u_max + u_lo)
    else:
        x = 0.0
    if x > 1.0:
        x = 1.0
    elif x < -1.0:
        x = -1.0
    return x


@jit
def dead_zone_inverse(x, u_lo, u_hi, u_max):
    """Command u (V) that opens the valve to x (the controller's dead-zone inverse).

    x is clipped to [-1, 1] first; x > 0: u = u_hi + x (u_max - u_hi); x < 0:
    u = u_lo + x (u_max + u_lo); x == 0: the band centre (u_lo + u_hi)/2.
    u lies in [-u_max, u_max] and dead_zone(u) == x.
    """
    if x > 1.0:
        x = 1.0
    elif x < -1.0:
        x = -1.0
    if x > 0.0:
        return u_hi + x * (u_max - u_hi)
    if x < 0.0:
        return u_lo + x * (u_max + u_lo)
    return 0.5 * (u_lo + u_hi)


@jit
def spool_step(u_s, u, dt, tau):
    """Spool voltage after dt (s) of the first-order lag with the command u (V) held.

    u_s(t+dt) = u_s + (u - u_s)(1 - exp(-dt/tau)), exact for any dt >= 0;
    tau <= 0 (no lag) gives u.
    """
    if tau <= 0.0:
        return u
    return spool_step_decay(u_s, u, math.expm1(-dt / tau))


@jit
def spool_step_decay(u_s, u, em1):
    """:func:`spool_step` with its decay em1 = expm1(-dt / tau) given (:func:`lag_decays`:
    a loop of equal steps computes it once)."""
    return u_s - (u - u_s) * em1


@jit
def lag_decays(dt, tau):
    """The spool lag's decays over a step dt [s]: exp(-dt / (2 tau)), exp(-dt / tau) and
    expm1(-dt / tau), as :func:`mean_opening` and :func:`spool_step` compute them (the same
    numbers, bit for bit); no lag (tau <= 0): (0, 0, -1), the limit tau -> 0."""
    if tau <= 0.0:
        return 0.0, 0.0, -1.0
    return math.exp(-0.5 * (0.0 + dt) / tau), math.exp(-dt / tau), math.expm1(-dt / tau)


@jit
def spool_over_step(u_s, u, dt, tau, u_lo, u_hi, u_max, decays):
    """The spool over a step dt > 0 [s] with the command u [V] held: (the mean opening,
    the spool voltage at its end), :func:`mean_opening` and :func:`spool_step` bit for bit,
    from the step's ``decays`` (:func:`lag_decays`: a loop of equal steps computes them
    once)."""
    if tau <= 0.0:
        return dead_zone(u, u_lo, u_hi, u_max), u
    e_half, e_end, em1 = decays
    return (mean_opening_decay(u_s, u, dt, tau, u_lo, u_hi, u_max, e_half, e_end),
            spool_step_decay(u_s, u, em1))


@jit
def _lag_integral(u_s0, u, tau, c, t0, t1, e_diff):
    """Integral over [t0, t1] of (u_s(t) - c) dt for u_s(t) = u + (u_s0 - u) exp(-t / tau);
    e_diff = exp(-t0 / tau) - exp(-t1 / tau)."""
    return (u - c) * (t1 - t0) + (u_s0 - u) * tau * e_diff


@jit
def _crossing(u_s0, u, tau, c, dt):
    """Time in (0, dt) at which the lagging spool passes the level c, or -1 if it does not."""
    a = u_s0 - u
    if a == 0.0:
        return -1.0
    r = (c - u) / a
    if r <= 0.0 or r >= 1.0:
        return -1.0
    t = -tau * math.log(r)
    return t if t < dt else -1.0


@jit
def mean_opening(u_s0, u, dt, tau, u_lo, u_hi, u_max):
    """Mean of the opening x = dead_zone(u_s(t)) over a step dt, the spool lagging toward u.

    u_s(t) = u + (u_s0 - u) exp(-t / tau) is monotone, and the dead zone is piecewise
    linear in u_s, so the mean is exact: split the step where u_s crosses u_lo and u_hi
    and integrate each piece in closed form. Using this instead of the opening at the end
    of the step matters where the spool sits at an edge of the overlap (where the
    dead-zone inverse puts it while the piston sticks): the end-of-step opening over- or
    under-states the flow of a whole step there. tau <= 0 or dt <= 0: the opening of u.
    (:func:`mean_opening_decay` with the step's decays given.)
    """
    if tau <= 0.0:
        return dead_zone(u, u_lo, u_hi, u_max)
    if dt <= 0.0:
        return dead_zone(u_s0, u_lo, u_hi, u_max)
    e_half, e_end, _em1 = lag_decays(dt, tau)
    return mean_opening_decay(u_s0, u, dt, tau, u_lo, u_hi, u_max, e_half, e_end)


@jit
def mean_opening_decay(u_s0, u, dt, tau, u_lo, u_hi, u_max, e_half, e_end):
    """:func:`mean_opening` for tau > 0 and dt > 0, with the step's decays
    e_half = exp(-dt / (2 tau)) and e_end = exp(-dt / tau) given (:func:`lag_decays`: a
    loop of equal steps computes them once; a step that the spool crosses an edge of the
    overlap in computes its pieces' own)."""
    t_a = _crossing(u_s0, u, tau, u_lo, dt)
    t_b = _crossing(u_s0, u, tau, u_hi, dt)
    if t_a > t_b:
        t_a, t_b = t_b, t_a
    total = 0.0
    t0 = 0.0
    for k in range(3):
        t1 = dt
        if k == 0 and t_a > 0.0:
            t1 = t_a
        elif k <= 1 and t_b > t0:
            t1 = t_b
        if t1 > t0:
            if t0 == 0.0 and t1 == dt:  # the whole step in one piece: exp(-0) = 1
                e_mid = e_half
                e_diff = 1.0 - e_end
            else:
                e_mid = math.exp(-0.5 * (t0 + t1) / tau)
                e_diff = math.exp(-t0 / tau) - math.exp(-t1 / tau)
            mid = u + (u_s0 - u) * e_mid
            if mid > u_hi:
                total += _lag_integral(u_s0, u, tau, u_hi, t0, t1, e_diff) / (u_max - u_hi)
            elif mid < u_lo:
                total += _lag_integral(u_s0, u, tau, u_lo, t0, t1, e_diff) / (u_max + u_lo)
        t0 = t1
        if t0 >= dt:
            break
    x = total / dt
    return min(max(x, -1.0), 1.0)


@jit
def open_edge_drops(positive, p_a, p_b, p_s, p_r):
    """Pressure drops (dp_A, dp_B) in Pa over the two valve edges open for a sign of x.

    positive (truthy: x >= 0, the spool extends): dp_A = p_s - p_a (supply -> a),
    dp_B = p_b - p_r (b -> tank); otherwise (x < 0): dp_A = p_a - p_r (a -> tank),
    dp_B = p_s - p_b (supply -> b). Both are positive when the oil flows the way the
    opening drives it. The flows (:func:`valve_flows`), the pressure step's Jacobian
    (:func:`pressure_step`) and the gain G of g_u (:func:`g_u_gain`) all take their
    edges from here.
    """
    if positive:
        return p_s - p_a, p_b - p_r
    return p_a - p_r, p_s - p_b


@jit
def orifice_flow(k, x, dp, dp_e):
    """Flow through one valve edge, k x R(dp), in m^3/s (the orifice equation).

    k: edge coefficient in m^3/(s sqrt(Pa)); x: opening in [-1, 1]; dp: pressure drop over
    the edge in Pa (from :func:`open_edge_drops`); dp_e: regularisation pressure in Pa
    (R = :func:`regularised_root`). Evaluated as (k x) R(dp).
    """
    return k * x * regularised_root(dp, dp_e)


@jit
def valve_flows(x, p_a, p_b, p_s, p_r, k_a, k_b, dp_e):
    """Valve flows (Q_a, Q_b) in m^3/s for the opening x in [-1, 1].

    x >= 0: Q_a = k_a x R(p_s - p_a), Q_b = k_b x R(p_b - p_r);
    x <  0: Q_a = k_a x R(p_a - p_r), Q_b = k_b x R(p_s - p_b).
    Q_a flows INTO chamber a, Q_b OUT of chamber b (:func:`open_edge_drops`,
    :func:`orifice_flow`). Pressures in Pa, k_a, k_b in m^3/(s sqrt(Pa)), dp_e in Pa.
    """
    d_a, d_b = open_edge_drops(x >= 0.0, p_a, p_b, p_s, p_r)
    return orifice_flow(k_a, x, d_a, dp_e), orifice_flow(k_b, x, d_b, dp_e)


@jit
def chamber_volumes(y, A_a, A_b, stroke, V_a0, V_b0):
    """Chamber volumes (V_a, V_b) in m^3: V_a0 + A_a y, V_b0 + A_b (stroke - y).

    y in m (0 = fully retracted), areas in m^2, dead volumes V_a0, V_b0 in m^3.
    Positive as long as the stroke stays within its end stops up to the dead
    volumes. Every chamber volume of the plant and the controller comes from here.
    """
    return V_a0 + A_a * y, V_b0 + A_b * (stroke - y)


@jit
def pressure_rates(y, ydot, p_a, p_b, Q_a, Q_b, A_a, A_b, stroke, V_a0, V_b0, beta, C_li):
    """Chamber pressure rates (dp_a/dt, dp_b/dt) in Pa/s.

    dp_a/dt = beta/V_a (Q_a - A_a ydot - C_li (p_a - p_b))
    dp_b/dt = beta/V_b (A_b ydot - Q_b + C_li (p_a - p_b))
    Q_a into a, Q_b out of b (m^3/s), ydot in m/s, beta in Pa,
    C_li in m^3/(s Pa); V_a, V_b from :func:`chamber_volumes`.
    """
    v_a, v_b = chamber_volumes(y, A_a, A_b, stroke, V_a0, V_b0)
    q_l = C_li * (p_a - p_b)
    return beta / v_a * (Q_a - A_a * ydot - q_l), beta / v_b * (A_b * ydot - Q_b + q_l)


@jit
def rates_and_jacobian(y, ydot, p_a, p_b, x, A_a, A_b, stroke, V_a0, V_b0, beta, C_li,
                       p_s, p_r, k_a, k_b, dp_e):
    """The chamber pressure rates (Pa/s, :func:`pressure_rates`) at the valve opening x,
    y, ydot held, and per chamber J = -d(rate)/dp = beta/V (k |x| R'(dp_edge) + C_li) >= 0
    (1/s), dp_edge the drop over the edge open for the sign of x (:func:`open_edge_drops`;
    x >= 0: p_s - p_a and p_b - p_r; x < 0: p_a - p_r and p_s - p_b). Returns
    (rate_a, rate_b, J_a, J_b): what the pressure steps below share."""
    d_a, d_b = open_edge_drops(x >= 0.0, p_a, p_b, p_s, p_r)
    q_a = orifice_flow(k_a, x, d_a, dp_e)
    q_b = orifice_flow(k_b, x, d_b, dp_e)
    r_a, r_b = pressure_rates(y, ydot, p_a, p_b, q_a, q_b, A_a, A_b, stroke, V_a0, V_b0, beta,
                              C_li)
    v_a, v_b = chamber_volumes(y, A_a, A_b, stroke, V_a0, V_b0)
    ax = abs(x)
    j_a = beta / v_a * (k_a * ax * regularised_root_slope(d_a, dp_e) + C_li)
    j_b = beta / v_b * (k_b * ax * regularised_root_slope(d_b, dp_e) + C_li)
    return r_a, r_b, j_a, j_b


@jit
def pressure_step(
    y, ydot, p_a, p_b, x, dt, A_a, A_b, stroke, V_a0, V_b0, beta, C_li,
    p_s, p_r, k_a, k_b, dp_e, p_min,
):
    """Chamber pressures (p_a, p_b) in Pa after dt (s), y, ydot and x held.

    One linearly implicit (Rosenbrock-Euler) step with the diagonal Jacobian:
    p_new = p + dt rate / (1 + dt J), with rate from :func:`pressure_rates`
    and, per chamber, J = -d(rate)/dp = beta/V (k |x| R'(dp_edge) + C_li) >= 0,
    dp_edge being the drop over the edge open for the sign of x
    (x >= 0: p_s - p_a and p_b - p_r; x < 0: p_a - p_r and p_s - p_b).
    Stable for any dt on the stiff valve-chamber part. Both results are then
    clamped to the cavitation floor p_min (Pa). The edges, flows and rates are
    those of :func:`open_edge_drops`, :func:`orifice_flow` and :func:`pressure_rates`.
    """
    r_a, r_b, j_a, j_b = rates_and_jacobian(y, ydot, p_a, p_b, x, A_a, A_b, stroke, V_a0,
                                            V_b0, beta, C_li, p_s, p_r, k_a, k_b, dp_e)
    pa_new = p_a + dt * r_a / (1.0 + dt * j_a)
    pb_new = p_b + dt * r_b / (1.0 + dt * j_b)
    if pa_new < p_min:
        pa_new = p_min
    if pb_new < p_min:
        pb_new = p_min
    return pa_new, pb_new


@jit
def pressure_step_exponential(
    y, ydot, p_a, p_b, x, dt, A_a, A_b, stroke, V_a0, V_b0, beta, C_li,
    p_s, p_r, k_a, k_b, dp_e, p_min,
):
    """Chamber pressures (p_a, p_b) in Pa after dt (s), y, ydot and x held: exponential
    Rosenbrock-Euler, second order.

    The rates and the diagonal Jacobian J >= 0 of :func:`pressure_step`, but
    p_new = p + rate (1 - exp(-dt J)) / J (dt rate when dt J < 1e-12): exact for the ODE
    linearised at p, so second order in dt where :func:`pressure_step` is first order,
    and like it stable for any dt (``|p - p_eq|`` never grows on an open edge). The
    valve flows of one chamber depend on its own pressure only, so the diagonal is the
    whole Jacobian of the flows (leakage couples the chambers: :func:`leakage_step`).
    Both results are then clamped to the cavitation floor p_min (Pa).
    """
    r_a, r_b, j_a, j_b = rates_and_jacobian(y, ydot, p_a, p_b, x, A_a, A_b, stroke, V_a0,
                                            V_b0, beta, C_li, p_s, p_r, k_a, k_b, dp_e)
    pa_new = p_a + r_a * _phi_dt(j_a, dt)
    pb_new = p_b + r_b * _phi_dt(j_b, dt)
    if pa_new < p_min:
        pa_new = p_min
    if pb_new < p_min:
        pb_new = p_min
    return pa_new, pb_new


@jit
def _phi_dt(j, dt):
    """(1 - exp(-j dt)) / j, the exact response to a unit rate over dt with decay j >= 0."""
    x = j * dt
    if x < 1e-12:
        return dt
    return -math.expm1(-x) / j


@jit
def leakage_step(p_a, p_b, V_a, V_b, beta, C_li, dt):
    """Cross-piston leakage alone over dt (s), chamber volumes held: exact and conservative.

    dp_a/dt = -beta/V_a C_li (p_a - p_b), dp_b/dt = +beta/V_b C_li (p_a - p_b), so the
    difference decays as exp(-lam dt), lam = beta C_li (1/V_a + 1/V_b), and the volume
    q = (dp_old - dp_new) / (beta (1/V_a + 1/V_b)) that leaves chamber a enters chamber b
    (V_a p_a + V_b p_b is unchanged to round-off, for any dt). The factors that do not
    depend on the pressures are :func:`leakage_transfer` (a caller that steps the same
    volumes and dt several times computes them once, :func:`leakage_step_transfer`).
    """
    return leakage_step_transfer(p_a, p_b, V_a, V_b, beta,
                                 leakage_transfer(V_a, V_b, beta, C_li, dt))


@jit
def leakage_transfer(V_a, V_b, beta, C_li, dt):
    """The pressure-independent factors of :func:`leakage_step`: (1 - exp(-lam dt),
    beta (1/V_a + 1/V_b)) with lam = beta C_li (1/V_a + 1/V_b) (dimensionless, Pa/m^3);
    (0, 0) without leakage (C_li <= 0 or dt <= 0: the pressures stay as they are)."""
    if C_li <= 0.0 or dt <= 0.0:
        return 0.0, 0.0
    s = 1.0 / V_a + 1.0 / V_b
    return -math.expm1(-beta * C_li * s * dt), beta * s


@jit
def leakage_step_transfer(p_a, p_b, V_a, V_b, beta, transfer):
    """:func:`leakage_step` with its factors ``transfer`` from :func:`leakage_transfer`:
    the volume q = (p_a - p_b) (1 - exp(-lam dt)) / (beta (1/V_a + 1/V_b)) goes from
    chamber a to chamber b (Pa in, Pa out)."""
    decay, bs = transfer
    if bs == 0.0:
        return p_a, p_b
    q = (p_a - p_b) * decay / bs
    return p_a - beta * q / V_a, p_b + beta * q / V_b


@jit
def hydraulic_force(p_a, p_b, A_a, A_b):
    """Hydraulic force f_H = A_a p_a - A_b p_b in N (positive extends)."""
    return A_a * p_a - A_b * p_b


@jit
def f_q(y, ydot, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta, C_li):
    """Valve-independent part of df_H/dt, in N/s.

    f_q = -beta ydot (A_a^2/V_a + A_b^2/V_b) - beta C_li (p_a - p_b)(A_a/V_a + A_b/V_b)

    The paper's Eq. 5 writes f_H for df_H/dt and says f_q depends on the
    motion only; with cross-piston leakage it also depends on the pressures
    (second term). V_a, V_b from :func:`chamber_volumes`.
    """
    v_a, v_b = chamber_volumes(y, A_a, A_b, stroke, V_a0, V_b0)
    return (-beta * ydot * (A_a * A_a / v_a + A_b * A_b / v_b)
            - beta * C_li * (p_a - p_b) * (A_a / v_a + A_b / v_b))


@jit
def g_u_gain(positive, y, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta, p_s, p_r, k_a, k_b, dp_e):
    """Gain G (N/s per unit opening) with g_u = x G for x on one side of zero.

    positive (truthy, x >= 0): G = beta (A_a k_a R(p_s - p_a)/V_a + A_b k_b R(p_b - p_r)/V_b)
    otherwise (x < 0):        G = beta (A_a k_a R(p_a - p_r)/V_a + A_b k_b R(p_s - p_b)/V_b)
    G > 0 while p_r < p_a, p_b < p_s; it can drop to or below 0 when a chamber
    reaches the pressure its open edge feeds from. Edges from :func:`open_edge_drops`,
    volumes from :func:`chamber_volumes`.
    """
    v_a, v_b = chamber_volumes(y, A_a, A_b, stroke, V_a0, V_b0)
    d_a, d_b = open_edge_drops(positive, p_a, p_b, p_s, p_r)
    r_a = regularised_root(d_a, dp_e)
    r_b = regularised_root(d_b, dp_e)
    return beta * (A_a * k_a * r_a / v_a + A_b * k_b * r_b / v_b)


@jit
def g_u(x, y, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta, p_s, p_r, k_a, k_b, dp_e):
    """Valve part of df_H/dt in N/s: g_u = x G(x >= 0) = beta (A_a Q_a/V_a + A_b Q_b/V_b).

    With :func:`f_q`, df_H/dt = f_q + g_u exactly along the pressure ODEs.
    """
    return x * g_u_gain(x >= 0.0, y, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta,
                        p_s, p_r, k_a, k_b, dp_e)


@jit
def g_u_inverse(g, y, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta, p_s, p_r, k_a, k_b, dp_e):
    """Opening x in [-1, 1] that produces the wanted g_u = g (N/s).

    The branch is the sign of g (x >= 0 iff g >= 0): x = g / max(G, G_FLOOR)
    with G = :func:`g_u_gain` on that side, then clipped to [-1, 1]. The floor
    (G_FLOOR = 1e-6 N/s) keeps x finite when a chamber sits at or beyond the
    pressure its open edge feeds from (G <= 0); x then saturates in the
    wanted direction.
    """
    gain = g_u_gain(g >= 0.0, y, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta,
                    p_s, p_r, k_a, k_b, dp_e)
    if not gain > G_FLOOR:  # also catches NaN
        gain = G_FLOOR
    x = g / gain
    if x > 1.0:
        x = 1.0
    elif x < -1.0:
        x = -1.0
    return x


# ---------------------------------------------------------------------------
# vectorised API over cylinders
# ---------------------------------------------------------------------------


class CylinderParams(NamedTuple):
    """Cylinder parameters, each a float64 array over cylinders, shape (n,).

    A_a: cap-side piston area (m^2); A_b: rod-side annulus area (m^2);
    stroke: stroke length (m); V_a0, V_b0: dead volumes at y = 0 / y = stroke
    (m^3); beta: effective bulk modulus (Pa); C_li: cross-piston leakage
    coefficient (m^3/(s Pa)); p_min: cavitation floor (Pa, gauge).
    """

    A_a: np.ndarray
    A_b: np.ndarray
    stroke: np.ndarray
    V_a0: np.ndarray
    V_b0: np.ndarray
    beta: np.ndarray
    C_li: np.ndarray
    p_min: np.ndarray


class ValveParams(NamedTuple):
    """Valve parameters, each a float64 array over cylinders, shape (n,).

    p_s, p_r: supply and return pressure (Pa, gauge); k_a, k_b: edge
    coefficients of the A and B edges (m^3/(s sqrt(Pa))); tau_spool: spool
    time constant (s); u_lo, u_hi: dead-zone band edges of the spool voltage
    (V, u_lo < 0 < u_hi); u_max: full-opening voltage (V); dp_e: orifice
    regularisation pressure (Pa).
    """

    p_s: np.ndarray
    p_r: np.ndarray
    k_a: np.ndarray
    k_b: np.ndarray
    tau_spool: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    u_max: np.ndarray
    dp_e: np.ndarray


def _arrays(*args):
    """Broadcast to one shape and flatten to contiguous float64 1-D arrays."""
    arrs = np.broadcast_arrays(*[np.asarray(a, dtype=np.float64) for a in args])
    shape = arrs[0].shape
    return shape, [np.ascontiguousarray(a).reshape(-1) for a in arrs]


@jit
def _derivs_loop(y, ydot, p_a, p_b, x, A_a, A_b, stroke, V_a0, V_b0, beta, C_li,
                 p_s, p_r, k_a, k_b, dp_e, out_a, out_b):
    for i in range(y.shape[0]):
        qa, qb = valve_flows(x[i], p_a[i], p_b[i], p_s[i], p_r[i], k_a[i], k_b[i], dp_e[i])
        out_a[i], out_b[i] = pressure_rates(y[i], ydot[i], p_a[i], p_b[i], qa, qb, A_a[i],
                                            A_b[i], stroke[i], V_a0[i], V_b0[i], beta[i],
                                            C_li[i])


@jit
def _force_terms_loop(y, ydot, p_a, p_b, A_a, A_b, stroke, V_a0, V_b0, beta, C_li,
                      p_s, p_r, k_a, k_b, dp_e, fq, gp, gm):
    for i in range(y.shape[0]):
        fq[i] = f_q(y[i], ydot[i], p_a[i], p_b[i], A_a[i], A_b[i], stroke[i], V_a0[i],
                    V_b0[i], beta[i], C_li[i])
        gp[i] = g_u_gain(True, y[i], p_a[i], p_b[i], A_a[i], A_b[i], stroke[i], V_a0[i],
                         V_b0[i], beta[i], p_s[i], p_r[i], k_a[i], k_b[i], dp_e[i])
        gm[i] = g_u_gain(False, y[i], p_a[i], p_b[i], A_a[i], A_b[i], stroke[i], V_a0[i],
                         V_b0[i], beta[i], p_s[i], p_r[i], k_a[i], k_b[i], dp_e[i])


def pressure_derivatives(y, ydot, p_a, p_b, x, cyl: CylinderParams, valve: ValveParams):
    """(dp_a/dt, dp_b/dt) in Pa/s: :func:`valve_flows` then :func:`pressure_rates`."""
    shape, a = _arrays(y, ydot, p_a, p_b, x, cyl.A_a, cyl.A_b, cyl.stroke, cyl.V_a0,
                       cyl.V_b0, cyl.beta, cyl.C_li, valve.p_s, valve.p_r, valve.k_a,
                       valve.k_b, valve.dp_e)
    out_a = np.empty(a[0].size)
    out_b = np.empty(a[0].size)
    _derivs_loop(*a, out_a, out_b)
    return out_a.reshape(shape), out_b.reshape(shape)


def force_rate_terms(y, ydot, p_a, p_b, cyl: CylinderParams, valve: ValveParams):
    """(f_q, G_plus, G_minus) in N/s: df_H/dt = f_q + x G_plus (x >= 0) or f_q + x G_minus."""
    shape, a = _arrays(y, ydot, p_a, p_b, cyl.A_a, cyl.A_b, cyl.stroke, cyl.V_a0, cyl.V_b0,
                       cyl.beta, cyl.C_li, valve.p_s, valve.p_r, valve.k_a, valve.k_b,
                       valve.dp_e)
    n = a[0].size
    fq, gp, gm = np.empty(n), np.empty(n), np.empty(n)
    _force_terms_loop(*a, fq, gp, gm)
    return fq.reshape(shape), gp.reshape(shape), gm.reshape(shape)


def equilibrium_pressure(force, A_a, A_b):
    """Common chamber pressure (Pa) that balances ``force`` (N) with p_a = p_b.

    p = force / (A_a - A_b): no flow across the piston, so with the valve
    closed and the piston at rest the state is an exact equilibrium.
    """
    return np.asarray(force, dtype=np.float64) / (np.asarray(A_a, dtype=np.float64)
                                                  - np.asarray(A_b, dtype=np.float64))
