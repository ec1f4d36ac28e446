"""Tests of hydrocascade.hydraulics against independent truths (docs/rig.md values)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydrocascade import hydraulics as h
from hydrocascade._jit import HAVE_NUMBA

try:
    from numba.core import config as numba_config
except ImportError:  # pragma: no cover
    numba_config = None

# --- rig values (docs/rig.md, "Cylinders" and "Valve") -----------------------
A_A = math.pi / 4 * 0.025**2
A_B = A_A - math.pi / 4 * 0.018**2
STROKE = 0.2
V_A0 = V_B0 = 3e-5
BETA = 1e9
C_LI = 1e-13
P_S = 50e5
P_R = 0.0
K_A = 1.886e-7
K_B = K_A / 2
TAU = 5e-3
U_LO, U_HI, U_MAX = -0.9, 1.1, 10.0
DP_E = 1e5
P_MIN = -0.95e5

CYL = (A_A, A_B, STROKE, V_A0, V_B0, BETA, C_LI)  # pressure_rates / f_q tail
GAIN = (A_A, A_B, STROKE, V_A0, V_B0, BETA, P_S, P_R, K_A, K_B, DP_E)  # g_u tail
VALVE = (P_S, P_R, K_A, K_B, DP_E)


def step(y, ydot, p_a, p_b, x, dt, c_li=C_LI, p_min=P_MIN):
    return h.pressure_step(y, ydot, p_a, p_b, x, dt, A_A, A_B, STROKE, V_A0, V_B0, BETA,
                           c_li, P_S, P_R, K_A, K_B, DP_E, p_min)


def rates(y, ydot, p_a, p_b, x, c_li=C_LI):
    q_a, q_b = h.valve_flows(x, p_a, p_b, *VALVE)
    return h.pressure_rates(y, ydot, p_a, p_b, q_a, q_b, A_A, A_B, STROKE, V_A0, V_B0, BETA,
                            c_li)


def random_states(rng, n, p_lo=-0.9e5, p_hi=60e5):
    y = rng.uniform(0.0, STROKE, n)
    ydot = rng.uniform(-0.5, 0.5, n)
    p_a = rng.uniform(p_lo, p_hi, n)
    p_b = rng.uniform(p_lo, p_hi, n)
    x = rng.uniform(-1.0, 1.0, n)
    x[:6] = [0.0, 1.0, -1.0, 1e-9, -1e-9, 0.5]
    return y, ydot, p_a, p_b, x


# --- rig derivations ----------------------------------------------------------


def test_rig_parameters_are_derived_consistently():
    k_datasheet = (8e-3 / 60) / math.sqrt(5e5)  # 8 L/min at 5 bar, unregularised
    assert k_datasheet == pytest.approx(1.8856e-7, rel=1e-4)
    assert abs(K_A - k_datasheet) / k_datasheet < 5e-4  # rig value is the rounded one
    assert A_A == pytest.approx(4.909e-4, rel=1e-4)
    assert A_B == pytest.approx(2.364e-4, rel=1e-4)
    assert A_A / A_B == pytest.approx(2.08, abs=0.01)


# --- 1. df_H/dt = f_q + g_u -------------------------------------------------------


def test_force_rate_equals_f_q_plus_g_u():
    rng = np.random.default_rng(1)
    for y, ydot, p_a, p_b, x in zip(*random_states(rng, 3000), strict=True):
        dp_a, dp_b = rates(y, ydot, p_a, p_b, x)
        lhs = A_A * dp_a - A_B * dp_b
        fq = h.f_q(y, ydot, p_a, p_b, *CYL)
        gu = h.g_u(x, y, p_a, p_b, *GAIN)
        scale = A_A * abs(dp_a) + A_B * abs(dp_b) + abs(fq) + abs(gu)
        assert abs(lhs - (fq + gu)) <= 1e-12 * scale
        # f_q is the valve-independent part: the closed valve leaves exactly f_q
        dp_a0, dp_b0 = rates(y, ydot, p_a, p_b, 0.0)
        assert abs(A_A * dp_a0 - A_B * dp_b0 - fq) <= 1e-12 * scale
        assert h.g_u(0.0, y, p_a, p_b, *GAIN) == 0.0


def test_f_q_leakage_term_depends_on_pressures():
    # the paper says f_q depends on motion only; with C_li it does not
    a = h.f_q(0.1, 0.0, 30e5, 10e5, *CYL)
    assert a < 0.0
    v_a, v_b = h.chamber_volumes(0.1, A_A, A_B, STROKE, V_A0, V_B0)
    assert a == pytest.approx(-BETA * C_LI * 20e5 * (A_A / v_a + A_B / v_b), rel=1e-14)
    assert h.f_q(0.1, 0.0, 30e5, 10e5, A_A, A_B, STROKE, V_A0, V_B0, BETA, 0.0) == 0.0


# --- 2. inverse of g_u ---------------------------------------------------------------


def test_g_u_inverse_round_trips_and_branch():
    rng = np.random.default_rng(2)
    y, _, p_a, p_b, _ = random_states(rng, 400, p_lo=0.5e5, p_hi=49.5e5)
    xs = np.concatenate([np.linspace(-1.0, 1.0, 41), [1e-6, -1e-6]])
    for yi, pa, pb in zip(y, p_a, p_b, strict=True):
        g_plus = h.g_u_gain(True, yi, pa, pb, *GAIN)
        g_minus = h.g_u_gain(False, yi, pa, pb, *GAIN)
        assert g_plus > 0.0 and g_minus > 0.0
        assert h.g_u_gain(1, yi, pa, pb, *GAIN) == g_plus
        assert h.g_u_gain(0, yi, pa, pb, *GAIN) == g_minus
        for x in xs:
            g = h.g_u(x, yi, pa, pb, *GAIN)
            assert math.copysign(1.0, g) == math.copysign(1.0, x) or x == 0.0
            assert h.g_u_inverse(g, yi, pa, pb, *GAIN) == pytest.approx(x, rel=1e-12,
                                                                        abs=1e-15)
        for s in np.linspace(0.0, 1.0, 11):
            for g in (s * g_plus, -s * g_minus):
                xi = h.g_u_inverse(g, yi, pa, pb, *GAIN)
                assert h.g_u(xi, yi, pa, pb, *GAIN) == pytest.approx(g, rel=1e-12, abs=1e-9)
        # branch: a positive request divides by G_plus, a negative one by G_minus
        g = 0.3 * min(g_plus, g_minus)
        assert h.g_u_inverse(g, yi, pa, pb, *GAIN) == pytest.approx(g / g_plus, rel=1e-13)
        assert h.g_u_inverse(-g, yi, pa, pb, *GAIN) == pytest.approx(-g / g_minus, rel=1e-13)
        # beyond the reachable range: saturated, same sign
        assert h.g_u_inverse(2.0 * g_plus, yi, pa, pb, *GAIN) == 1.0
        assert h.g_u_inverse(-2.0 * g_minus, yi, pa, pb, *GAIN) == -1.0


def test_g_u_inverse_finite_at_and_beyond_supply():
    # cap side at supply, rod side at tank: G_plus == 0 exactly
    assert h.g_u_gain(True, 0.1, P_S, P_R, *GAIN) == 0.0
    assert h.g_u_inverse(1e5, 0.1, P_S, P_R, *GAIN) == 1.0
    # cap side beyond supply: G_plus < 0, still the wanted direction, finite
    assert h.g_u_gain(True, 0.1, P_S + 1e5, P_R, *GAIN) < 0.0
    assert h.g_u_inverse(1e5, 0.1, P_S + 1e5, P_R, *GAIN) == 1.0
    assert h.g_u_inverse(1e-9, 0.1, P_S + 1e5, P_R, *GAIN) == pytest.approx(1e-9 / h.G_FLOOR)
    # the negative side at its limit too
    assert h.g_u_gain(False, 0.1, P_R, P_S, *GAIN) == 0.0
    assert h.g_u_inverse(-1e5, 0.1, P_R, P_S, *GAIN) == -1.0
    assert h.g_u_inverse(0.0, 0.1, P_S, P_R, *GAIN) == 0.0


# --- 3. dead zone ---------------------------------------------------------------------


def test_dead_zone_inverse_then_dead_zone_is_identity():
    xs = np.concatenate([np.linspace(-1.0, 1.0, 2001), np.geomspace(1e-12, 1.0, 50),
                         -np.geomspace(1e-12, 1.0, 50)])
    for x in xs[xs != 0.0]:
        u = h.dead_zone_inverse(x, U_LO, U_HI, U_MAX)
        assert -U_MAX <= u <= U_MAX
        assert not (U_LO < u < U_HI)
        assert h.dead_zone(u, U_LO, U_HI, U_MAX) == pytest.approx(x, abs=2e-15)
    u0 = h.dead_zone_inverse(0.0, U_LO, U_HI, U_MAX)
    assert u0 == pytest.approx(0.1) and h.dead_zone(u0, U_LO, U_HI, U_MAX) == 0.0
    assert h.dead_zone_inverse(3.0, U_LO, U_HI, U_MAX) == U_MAX
    assert h.dead_zone_inverse(-3.0, U_LO, U_HI, U_MAX) == -U_MAX


def test_dead_zone_shape():
    dz = lambda u: h.dead_zone(u, U_LO, U_HI, U_MAX)  # noqa: E731
    for u in np.linspace(U_LO, U_HI, 101):
        assert dz(u) == 0.0
    # docs/rig.md's explicit formulas
    for u in (1.5, 4.0, 9.99):
        assert dz(u) == pytest.approx((u - 1.1) / 8.9, rel=1e-14)
    for u in (-1.5, -4.0, -9.99):
        assert dz(u) == pytest.approx((u + 0.9) / 9.1, rel=1e-14)
    # continuous at the band edges
    for edge in (U_LO, U_HI):
        for eps in (1e-6, 1e-9, 1e-12):
            assert abs(dz(edge + eps)) <= eps / 8.0
            assert abs(dz(edge - eps)) <= eps / 8.0
    # monotone, saturated at +-10 V
    us = np.linspace(-15.0, 15.0, 30001)
    xs = np.array([dz(u) for u in us])
    assert np.all(np.diff(xs) >= 0.0)
    assert dz(U_MAX) == 1.0 and dz(-U_MAX) == -1.0
    assert np.all(xs[us >= U_MAX] == 1.0) and np.all(xs[us <= -U_MAX] == -1.0)


# --- 4. spool lag ------------------------------------------------------------------


def test_spool_step_exact():
    u_s0, u = -3.0, 7.5
    for dt in (1e-7, 1e-4, 1e-3, TAU, 0.05, 10.0):
        exact = u + (u_s0 - u) * math.exp(-dt / TAU)
        assert h.spool_step(u_s0, u, dt, TAU) == pytest.approx(exact, rel=1e-14, abs=1e-14)
        half = h.spool_step(h.spool_step(u_s0, u, dt / 2, TAU), u, dt / 2, TAU)
        assert half == pytest.approx(h.spool_step(u_s0, u, dt, TAU), abs=1e-14)
    v = u_s0
    for _ in range(1000):
        v = h.spool_step(v, u, 1e-5, TAU)
    assert v == pytest.approx(u + (u_s0 - u) * math.exp(-1e-2 / TAU), abs=1e-13)
    assert h.spool_step(u_s0, u, 0.0, TAU) == u_s0
    assert h.spool_step(u_s0, u, 1e-3, 0.0) == u
    assert h.spool_step(u_s0, u, 1e-3, -1.0) == u


# --- 5. regularised root -------------------------------------------------------------


def test_regularised_root():
    rng = np.random.default_rng(5)
    dps = np.concatenate([rng.normal(0, 3e5, 300), rng.uniform(-1e8, 1e8, 100)])
    for dp in dps:
        r = h.regularised_root(dp, DP_E)
        assert h.regularised_root(-dp, DP_E) == -r
        slope = h.regularised_root_slope(dp, DP_E)
        assert slope > 0.0
        step_ = 1e-4 * max(abs(dp), DP_E)
        fd = (h.regularised_root(dp + step_, DP_E) - h.regularised_root(dp - step_, DP_E)) / (
            2 * step_)
        assert slope == pytest.approx(fd, rel=1e-6)
    assert h.regularised_root(0.0, DP_E) == 0.0
    assert h.regularised_root_slope(0.0, DP_E) == pytest.approx(1 / math.sqrt(DP_E), rel=1e-15)
    # -> sqrt for large drops: relative error 1 - (1 + 1e-4)^(-1/4) ~ 2.5e-5 at 100 dp_e
    dp = 100 * DP_E
    err = 1 - h.regularised_root(dp, DP_E) / math.sqrt(dp)
    assert err == pytest.approx(1 - (1 + 1e-4) ** -0.25, rel=1e-6)
    assert 0 < err < 1e-3
    assert 1 - h.regularised_root(1e4 * DP_E, DP_E) / math.sqrt(1e4 * DP_E) < 1e-8


# --- 6. datasheet point --------------------------------------------------------------


def test_orifice_flow_at_datasheet_point():
    q_nom = 8e-3 / 60  # 8 L/min
    reg = (1 + (DP_E / 5e5) ** 2) ** -0.25  # regularisation factor at 5 bar, 0.990
    q_a, q_b = h.valve_flows(1.0, P_S - 5e5, 5e5, *VALVE)
    assert q_a == pytest.approx(q_nom * reg, rel=5e-4)  # k_a rounded to 4 digits
    assert abs(q_a - q_nom) / q_nom < 0.011  # within the regularisation error
    assert q_b == pytest.approx(0.5 * q_a, rel=1e-15)  # B edges pass half
    q_a, q_b = h.valve_flows(-1.0, 5e5, P_S - 5e5, *VALVE)
    assert q_a == pytest.approx(-q_nom * reg, rel=5e-4)  # a drains to tank
    assert q_b == pytest.approx(-0.5 * q_nom * reg, rel=5e-4)  # supply fills b
    # linear in the opening
    q_half, _ = h.valve_flows(0.5, P_S - 5e5, 5e5, *VALVE)
    assert q_half == pytest.approx(0.5 * h.valve_flows(1.0, P_S - 5e5, 5e5, *VALVE)[0],
                                   rel=1e-15)
    assert h.valve_flows(0.0, 1e5, 4e6, *VALVE) == (0.0, 0.0)


# --- 7. closed valve, leakage, oil mass ---------------------------------------------


def test_closed_valve_equal_pressures_is_exact_equilibrium():
    p_eq = float(h.equilibrium_pressure(1.18e3, A_A, A_B))
    assert h.hydraulic_force(p_eq, p_eq, A_A, A_B) == pytest.approx(1.18e3, rel=1e-14)
    p_a = p_b = p_eq
    for _ in range(2000):
        p_a, p_b = step(0.1055, 0.0, p_a, p_b, 0.0, 1e-3)
    assert p_a == p_eq and p_b == p_eq


def test_leakage_equalises_with_analytic_time_constant():
    y = 0.1
    v_a, v_b = h.chamber_volumes(y, A_A, A_B, STROKE, V_A0, V_B0)
    tau_l = 1.0 / (BETA * C_LI * (1 / v_a + 1 / v_b))
    assert tau_l == pytest.approx(0.32, rel=0.02)
    p_a, p_b = 30e5, 10e5
    d0 = p_a - p_b
    m0 = v_a * p_a + v_b * p_b
    p_mean = m0 / (v_a + v_b)
    dt, n = 1e-4, 10000  # 1 s, about 3 time constants
    for _ in range(n):
        p_a, p_b = step(y, 0.0, p_a, p_b, 0.0, dt)
    t = n * dt
    assert (p_a - p_b) / d0 == pytest.approx(math.exp(-t / tau_l), rel=2e-4)
    assert p_a > p_mean > p_b
    # oil mass: the diagonal step conserves V_a p_a + V_b p_b only up to O(dt)
    assert abs(v_a * p_a + v_b * p_b - m0) / (v_a * d0) < 1e-4


def test_leakage_conserves_oil_mass_when_volumes_equal():
    y = A_B * STROKE / (A_A + A_B)  # V_a == V_b: the diagonal step is exactly conservative
    v_a, v_b = h.chamber_volumes(y, A_A, A_B, STROKE, V_A0, V_B0)
    assert v_a == pytest.approx(v_b, rel=1e-14)
    p_a, p_b = 45e5, -0.5e5
    m0 = v_a * p_a + v_b * p_b
    for _ in range(3000):
        p_a, p_b = step(y, 0.0, p_a, p_b, 0.0, 1e-3)
        assert abs(v_a * p_a + v_b * p_b - m0) <= 1e-11 * abs(v_a * 45e5)
    assert abs(p_a - p_b) < 0.05 * 45.5e5


def test_leakage_step_is_the_exact_exponential_and_conserves_oil():
    """Leakage alone, volumes held: (p_a - p_b) decays as exp(-lam dt), lam = beta C_li
    (1/V_a + 1/V_b), in one step of any length, and V_a p_a + V_b p_b stays put."""
    y = 0.13
    v_a, v_b = h.chamber_volumes(y, A_A, A_B, STROKE, V_A0, V_B0)
    lam = BETA * C_LI * (1 / v_a + 1 / v_b)
    for dt in (1e-5, 1e-3, 0.3, 10.0):
        p_a, p_b = h.leakage_step(30e5, 10e5, v_a, v_b, BETA, C_LI, dt)
        assert (p_a - p_b) / 20e5 == pytest.approx(math.exp(-lam * dt), rel=1e-9)
        assert v_a * p_a + v_b * p_b == pytest.approx(v_a * 30e5 + v_b * 10e5, rel=1e-15)
    assert h.leakage_step(30e5, 10e5, v_a, v_b, BETA, 0.0, 1e-3) == (30e5, 10e5)
    assert h.leakage_step(30e5, 10e5, v_a, v_b, BETA, C_LI, 0.0) == (30e5, 10e5)


def _leakage_step_in_one_piece(p_a, p_b, V_a, V_b, beta, C_li, dt):
    """The leakage step as one expression, the form the plant had before its factors were
    split out (the reference the split form must reproduce bit for bit)."""
    if C_li <= 0.0 or dt <= 0.0:
        return p_a, p_b
    s = 1.0 / V_a + 1.0 / V_b
    q = (p_a - p_b) * (-math.expm1(-beta * C_li * s * dt)) / (beta * s)
    return p_a - beta * q / V_a, p_b + beta * q / V_b


def test_leakage_with_its_factors_given_is_the_same_step_bit_for_bit():
    """The sub-step loops compute the leakage factors once per volume pair
    (leakage_transfer); leakage_step_transfer with them, and leakage_step, give exactly
    the step written as one expression."""
    rng = np.random.default_rng(7)
    for _ in range(2000):
        p_a, p_b = rng.uniform(-0.9e5, 60e5, 2)
        v_a, v_b = 10 ** rng.uniform(-7, -4, 2)
        c_li = 0.0 if rng.uniform() < 0.1 else 10 ** rng.uniform(-15, -10)
        dt = 0.0 if rng.uniform() < 0.05 else 10 ** rng.uniform(-6, -1)
        beta = 10 ** rng.uniform(8, 9.5)
        want = _leakage_step_in_one_piece(p_a, p_b, v_a, v_b, beta, c_li, dt)
        tr = h.leakage_transfer(v_a, v_b, beta, c_li, dt)
        assert h.leakage_step_transfer(p_a, p_b, v_a, v_b, beta, tr) == want
        assert h.leakage_step(p_a, p_b, v_a, v_b, beta, c_li, dt) == want


def test_oil_mass_drift_is_first_order_in_dt():
    y = 0.15
    v_a, v_b = h.chamber_volumes(y, A_A, A_B, STROKE, V_A0, V_B0)
    drifts = []
    for dt in (4e-3, 2e-3, 1e-3):
        p_a, p_b = 30e5, 10e5
        m0 = v_a * p_a + v_b * p_b
        for _ in range(round(2.0 / dt)):
            p_a, p_b = step(y, 0.0, p_a, p_b, 0.0, dt)
        drifts.append(abs(v_a * p_a + v_b * p_b - m0))
    assert drifts[0] / drifts[1] == pytest.approx(2.0, rel=0.05)
    assert drifts[1] / drifts[2] == pytest.approx(2.0, rel=0.05)


# --- 8. stability and convergence ----------------------------------------------------


def _explicit(y, ydot, p_a, p_b, x, dt, c_li):
    r_a, r_b = rates(y, ydot, p_a, p_b, x, c_li)
    return p_a + dt * r_a, p_b + dt * r_b


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
@pytest.mark.parametrize("p_a0", [P_S - 1e5, P_S - 10e5, 0.0])
def test_stiff_corner_stays_bounded_explicit_does_not(dt, p_a0):
    # y = 0: V_a = 3e-5 m^3, full opening towards supply; explicit rate ~ 1e4 1/s
    y, x = 0.0, 1.0
    j = BETA / V_A0 * K_A * h.regularised_root_slope(P_S - p_a0, DP_E)
    assert j > 1e3
    p_a, p_b = p_a0, 0.0
    dist = [abs(P_S - p_a)]
    for _ in range(300):
        p_a, p_b = step(y, 0.0, p_a, p_b, x, dt, c_li=0.0)
        dist.append(abs(P_S - p_a))
    dist = np.array(dist)
    assert np.all(np.isfinite(dist))
    # distance to supply never grows: bounded by the start, monotone towards p_s
    assert np.all(np.diff(dist) <= 1e-9 * dist[0])
    assert dist[-1] < 1.0  # Pa
    assert p_b == 0.0
    # explicit Euler at the same dt: overshoots past supply by more than it started
    # below it, and keeps ringing (2-cycle at |d| ~ (dt beta k / V)^2 / 4)
    e_a, e_b = p_a0, 0.0
    e_dist = [abs(P_S - e_a)]
    for _ in range(300):
        e_a, e_b = _explicit(y, 0.0, e_a, e_b, x, dt, 0.0)
        e_dist.append(abs(P_S - e_a))
    e_first = _explicit(y, 0.0, p_a0, 0.0, x, dt, 0.0)[0]
    assert e_first > P_S and e_dist[1] > 1.8 * e_dist[0]
    assert min(e_dist[-50:]) > 1e5


def test_stiff_corner_monotone_below_the_overshoot_bound():
    # no overshoot of p_s while dt * beta k / V * max(s^2/2/(1+s^2)^(5/4)) / sqrt(dp_e) <= 1
    c = BETA / V_A0 * K_A
    dt_max = math.sqrt(DP_E) / (c * 2 * 5**-1.25)
    assert dt_max == pytest.approx(1.88e-4, rel=0.01)
    for p_a0 in (0.0, 30e5, P_S - 2e5, P_S - 1e4):
        for dt in (0.99 * dt_max, dt_max / 10):
            p_a = p_a0
            for _ in range(2000):
                new, _ = step(0.0, 0.0, p_a, 0.0, 1.0, dt, c_li=0.0)
                assert p_a <= new <= P_S
                p_a = new
            assert P_S - p_a < 10.0
    # just above the bound, a start at s = dp/dp_e = 2 does overshoot
    new, _ = step(0.0, 0.0, P_S - 2 * DP_E, 0.0, 1.0, 1.2 * dt_max, c_li=0.0)
    assert new > P_S


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_stiff_corner_rod_side_and_leakage_bounded(dt):
    # rod side at y = stroke drains to tank through the B edge; with the rig's leakage on
    p_a, p_b = 20e5, 45e5
    for _ in range(400):
        p_a, p_b = step(STROKE, 0.0, p_a, p_b, 1.0, dt)
        # each chamber's distance to the pressure it tends to never exceeds its start
        assert P_MIN <= p_b <= 45e5 and abs(p_a - P_S) <= 30e5 and math.isfinite(p_a)
    r_a, r_b = rates(STROKE, 0.0, p_a, p_b, 1.0)
    # converged to the fixed point of the ODE (leak-balanced, close to p_s and p_r)
    assert abs(r_a) * dt < 1e-3 and abs(r_b) * dt < 1e-3
    assert P_S - 2e3 < p_a < P_S and 0.0 < p_b < 2e3


def _rk4(y, ydot, p_a, p_b, x, t_end, n):
    dt = t_end / n
    for _ in range(n):
        k1 = rates(y, ydot, p_a, p_b, x)
        k2 = rates(y, ydot, p_a + dt / 2 * k1[0], p_b + dt / 2 * k1[1], x)
        k3 = rates(y, ydot, p_a + dt / 2 * k2[0], p_b + dt / 2 * k2[1], x)
        k4 = rates(y, ydot, p_a + dt * k3[0], p_b + dt * k3[1], x)
        p_a += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        p_b += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return p_a, p_b


@pytest.mark.parametrize("x", [0.6, -0.4])
def test_pressure_step_converges_first_order(x):
    y, ydot, p_a0, p_b0, t_end = 0.1, 0.05, 20e5, 10e5, 2e-3
    ref = np.array(_rk4(y, ydot, p_a0, p_b0, x, t_end, 8000))
    ref2 = np.array(_rk4(y, ydot, p_a0, p_b0, x, t_end, 4000))
    assert np.max(np.abs(ref - ref2)) < 1e-3  # Pa: the reference is converged
    errs = []
    for n in (20, 40, 80, 160, 320):
        p_a, p_b = p_a0, p_b0
        for _ in range(n):
            p_a, p_b = step(y, ydot, p_a, p_b, x, t_end / n)
        errs.append(np.max(np.abs(np.array([p_a, p_b]) - ref)))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all(ratios > 1.7) and np.all(ratios < 2.3), ratios
    assert abs(ratios[-1] - 2.0) < 0.1
    assert errs[-1] < 1e-3 * abs(ref[0] - p_a0)


# --- 9. cavitation floor ----------------------------------------------------------


@pytest.mark.parametrize("x", [0.0, 1.0])
def test_cavitation_floor_under_violent_retraction(x):
    y, ydot, dt = 0.1, -2.0, 1e-3
    # without the floor this step would take the rod side far below -0.95e5 Pa
    _, p_b_free = step(y, ydot, 20e5, 1e5, x, dt, p_min=-math.inf)
    assert p_b_free < 10 * P_MIN
    p_a, p_b = step(y, ydot, 20e5, 1e5, x, dt)
    assert p_b == P_MIN
    for _ in range(20):
        y += ydot * dt * 0.01  # piston moving, still well within the stroke
        p_a, p_b = step(y, ydot, p_a, p_b, x, dt)
        assert p_b >= P_MIN and p_a >= P_MIN and math.isfinite(p_a)
    assert p_b == P_MIN


# --- 10. compiled == plain Python ----------------------------------------------


def _py(kernel):
    return getattr(kernel, "py_func", kernel)


def test_compiled_equals_python():
    rng = np.random.default_rng(10)
    ys, ydots, pas, pbs, xs = random_states(rng, 200)
    cases = []
    for y, ydot, pa, pb, x in zip(ys, ydots, pas, pbs, xs, strict=True):
        q_a, q_b = rng.normal(0, 1e-4, 2)
        g = rng.normal(0, 2e6)
        u_s, u = rng.uniform(-12, 12, 2)
        dt = 10 ** rng.uniform(-6, -1)
        cases += [
            (h.regularised_root, (pa - pb, DP_E)),
            (h.regularised_root_slope, (pa - pb, DP_E)),
            (h.dead_zone, (u_s, U_LO, U_HI, U_MAX)),
            (h.dead_zone_inverse, (x * 1.2, U_LO, U_HI, U_MAX)),
            (h.spool_step, (u_s, u, dt, TAU)),
            (h.open_edge_drops, (True, pa, pb, P_S, P_R)),
            (h.open_edge_drops, (False, pa, pb, P_S, P_R)),
            (h.orifice_flow, (K_A, x, pa - pb, DP_E)),
            (h.valve_flows, (x, pa, pb, *VALVE)),
            (h.chamber_volumes, (y, A_A, A_B, STROKE, V_A0, V_B0)),
            (h.pressure_rates, (y, ydot, pa, pb, q_a, q_b, *CYL)),
            (h.pressure_step, (y, ydot, pa, pb, x, dt, *CYL, *VALVE, P_MIN)),
            (h.hydraulic_force, (pa, pb, A_A, A_B)),
            (h.f_q, (y, ydot, pa, pb, *CYL)),
            (h.g_u_gain, (True, y, pa, pb, *GAIN)),
            (h.g_u_gain, (False, y, pa, pb, *GAIN)),
            (h.g_u, (x, y, pa, pb, *GAIN)),
            (h.g_u_inverse, (g, y, pa, pb, *GAIN)),
        ]
    if HAVE_NUMBA and not numba_config.DISABLE_JIT:
        assert all(hasattr(k, "py_func") for k, _ in cases)  # really compiled
    for kernel, args in cases:
        a = np.atleast_1d(np.asarray(kernel(*args), dtype=float))
        b = np.atleast_1d(np.asarray(_py(kernel)(*args), dtype=float))
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=0.0, err_msg=kernel.__name__)


# --- vectorised API --------------------------------------------------------------


def _params(n):
    full = lambda v: np.full(n, float(v))  # noqa: E731
    cyl = h.CylinderParams(full(A_A), full(A_B), full(STROKE), full(V_A0), full(V_B0),
                           full(BETA), full(C_LI), full(P_MIN))
    valve = h.ValveParams(full(P_S), full(P_R), full(K_A), full(K_B), full(TAU), full(U_LO),
                          full(U_HI), full(U_MAX), full(DP_E))
    return cyl, valve


def test_vectorised_api_equals_kernels():
    n = 7
    rng = np.random.default_rng(11)
    y, ydot, p_a, p_b, x = random_states(rng, n)
    cyl, valve = _params(n)
    cyl = cyl._replace(A_a=cyl.A_a * np.linspace(0.9, 1.1, n))  # per-cylinder parameters
    dp_a, dp_b = h.pressure_derivatives(y, ydot, p_a, p_b, x, cyl, valve)
    fq, gp, gm = h.force_rate_terms(y, ydot, p_a, p_b, cyl, valve)
    for i in range(n):
        cyl_i = (cyl.A_a[i], A_B, STROKE, V_A0, V_B0, BETA, C_LI)
        q_a, q_b = h.valve_flows(x[i], p_a[i], p_b[i], *VALVE)
        assert (dp_a[i], dp_b[i]) == h.pressure_rates(y[i], ydot[i], p_a[i], p_b[i], q_a, q_b,
                                                      *cyl_i)
        assert fq[i] == h.f_q(y[i], ydot[i], p_a[i], p_b[i], *cyl_i)
        gain_i = (cyl.A_a[i], A_B, STROKE, V_A0, V_B0, BETA, P_S, P_R, K_A, K_B, DP_E)
        assert gp[i] == h.g_u_gain(True, y[i], p_a[i], p_b[i], *gain_i)
        assert gm[i] == h.g_u_gain(False, y[i], p_a[i], p_b[i], *gain_i)
        # the force-rate terms reassemble df_H/dt
        lhs = cyl.A_a[i] * dp_a[i] - A_B * dp_b[i]
        rhs = fq[i] + x[i] * (gp[i] if x[i] >= 0 else gm[i])
        assert lhs == pytest.approx(rhs, rel=1e-12, abs=1e-12 * abs(fq[i]) + 1e-6)
    assert dp_a.shape == (n,) and gm.shape == (n,)


def test_one_home_per_hydraulic_equation():
    """The flows, the pressure step and the gain G share the edges, orifice law and volumes.

    Each is rebuilt here from :func:`open_edge_drops`, :func:`orifice_flow`,
    :func:`chamber_volumes` and :func:`pressure_rates` and must agree bit for bit.
    """
    rng = np.random.default_rng(12)
    ys, ydots, pas, pbs, xs = random_states(rng, 300)
    xs[:10] = 0.0
    xs[10:20] = -0.0
    for y, ydot, pa, pb, x in zip(ys, ydots, pas, pbs, xs, strict=True):
        d_a, d_b = h.open_edge_drops(x >= 0.0, pa, pb, P_S, P_R)
        if x >= 0.0:
            assert (d_a, d_b) == (P_S - pa, pb - P_R)
        else:
            assert (d_a, d_b) == (pa - P_R, P_S - pb)
        q = (h.orifice_flow(K_A, x, d_a, DP_E), h.orifice_flow(K_B, x, d_b, DP_E))
        assert q == h.valve_flows(x, pa, pb, *VALVE)
        assert q[0] == K_A * x * h.regularised_root(d_a, DP_E)
        v_a, v_b = h.chamber_volumes(y, A_A, A_B, STROKE, V_A0, V_B0)
        assert (v_a, v_b) == (V_A0 + A_A * y, V_B0 + A_B * (STROKE - y))
        r_a, r_b = h.pressure_rates(y, ydot, pa, pb, *q, *CYL)
        dt = 1e-4
        j_a = BETA / v_a * (K_A * abs(x) * h.regularised_root_slope(d_a, DP_E) + C_LI)
        j_b = BETA / v_b * (K_B * abs(x) * h.regularised_root_slope(d_b, DP_E) + C_LI)
        step = h.pressure_step(y, ydot, pa, pb, x, dt, *CYL, *VALVE, -math.inf)
        assert step == (pa + dt * r_a / (1.0 + dt * j_a), pb + dt * r_b / (1.0 + dt * j_b))
        gain = BETA * (A_A * K_A * h.regularised_root(d_a, DP_E) / v_a
                       + A_B * K_B * h.regularised_root(d_b, DP_E) / v_b)
        assert h.g_u_gain(x >= 0.0, y, pa, pb, *GAIN) == gain


def test_equilibrium_pressure_is_an_equilibrium():
    cyl, valve = _params(2)
    force = np.array([1.2e3, -300.0])
    p = h.equilibrium_pressure(force, cyl.A_a, cyl.A_b)
    assert p[0] == pytest.approx(1.2e3 / (math.pi / 4 * 0.018**2), rel=1e-14)
    np.testing.assert_allclose(h.hydraulic_force(p, p, cyl.A_a, cyl.A_b), force, rtol=1e-14)
    u_closed = [h.dead_zone_inverse(0.0, U_LO, U_HI, U_MAX) for _ in range(2)]
    x = np.array([h.dead_zone(u, U_LO, U_HI, U_MAX) for u in u_closed])
    assert np.all(x == 0.0)
    dp_a, dp_b = h.pressure_derivatives(np.array([0.1, 0.05]), np.zeros(2), p, p, x, cyl,
                                        valve)
    assert np.all(dp_a == 0.0) and np.all(dp_b == 0.0)


def test_spool_step_with_its_decays_given_is_the_same_step_bit_for_bit():
    """The sub-step loops compute the lag's decays once (lag_decays); mean_opening_decay,
    spool_step_decay and spool_over_step then give exactly what mean_opening and spool_step
    give, inside the overlap, beyond it and across its edges (where the step is split)."""
    rng = np.random.default_rng(5)
    lo, hi, umax = -0.9, 1.1, 10.0
    crossed = 0
    for _ in range(2000):
        us0, u = rng.uniform(-3, 3, 2)
        dt = 10 ** rng.uniform(-6, -2)
        tau = 10 ** rng.uniform(-4, -1)
        e_half, e_end, em1 = h.lag_decays(dt, tau)
        assert h.mean_opening_decay(us0, u, dt, tau, lo, hi, umax, e_half, e_end) == \
            h.mean_opening(us0, u, dt, tau, lo, hi, umax)
        assert h.spool_step_decay(us0, u, em1) == h.spool_step(us0, u, dt, tau)
        assert h.spool_over_step(us0, u, dt, tau, lo, hi, umax, (e_half, e_end, em1)) == \
            (h.mean_opening(us0, u, dt, tau, lo, hi, umax), h.spool_step(us0, u, dt, tau))
        end = h.spool_step(us0, u, dt, tau)
        crossed += min(us0, end) < hi < max(us0, end) or min(us0, end) < lo < max(us0, end)
    assert crossed > 100  # the split steps were exercised
    # no lag: the opening of the command, and the spool at it
    assert h.spool_over_step(0.3, 5.0, 1e-4, 0.0, lo, hi, umax, h.lag_decays(1e-4, 0.0)) == \
        (h.mean_opening(0.3, 5.0, 1e-4, 0.0, lo, hi, umax), 5.0)


def test_mean_opening_is_the_exact_average_over_the_lagging_spool():
    """mean_opening = (1/dt) int dead_zone(u_s(t)) dt, u_s(t) = u + (u_s0 - u) exp(-t/tau)."""
    from hydrocascade.hydraulics import mean_opening

    rng = np.random.default_rng(11)
    tau, lo, hi, umax = 5e-3, -0.9, 1.1, 10.0
    for _ in range(200):
        us0, u = rng.uniform(-10, 10, 2)
        dt = 10 ** rng.uniform(-5, -1)
        t = (np.arange(20000) + 0.5) / 20000 * dt
        us = u + (us0 - u) * np.exp(-t / tau)
        x = np.where(us > hi, (us - hi) / (umax - hi),
                     np.where(us < lo, (us - lo) / (umax + lo), 0.0))
        assert mean_opening(us0, u, dt, tau, lo, hi, umax) == pytest.approx(np.mean(x), abs=1e-8)
    # spool parked at an edge: the opening grows from 0, so its mean is about half the
    # end-of-step opening (which a plain step would use for the whole step)
    end = h.dead_zone(h.spool_step(1.1, 5.0, 1e-4, tau), lo, hi, umax)
    assert mean_opening(1.1, 5.0, 1e-4, tau, lo, hi, umax) == pytest.approx(0.5 * end, rel=0.01)
    assert mean_opening(1.1, -0.9, 1e-3, tau, lo, hi, umax) == 0.0
    # no lag: the opening of the command
    no_lag = mean_opening(0.0, 5.0, 1e-3, 0.0, lo, hi, umax)
    assert no_lag == pytest.approx((5.0 - hi) / (umax - hi))
