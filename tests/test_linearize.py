"""The linearised sampled loop (hydrocascade.linearize) against the full simulation.

* the linear model's step response against a small-signal run of the nonlinear loop from
  the paper run's state in its 6-12 s hold (a 0.01 N m torque step, 200 ms);
* its A against a finite difference of one whole controller period of the nonlinear loop;
* a known limit: valve closed, friction off, the oil-spring mode at the hydraulic natural
  frequency sqrt(beta (A_a^2/V_a + A_b^2/V_b) / m_eff), m_eff = H / J-bar^2;
* the spool lag deciding the gain map's K_obs = 20 boundary; the free elbow of paper-2dof;
* the margins against python-control's, the describing function's limits, the command line.
"""

from __future__ import annotations

import json
import math
import warnings

import mujoco
import numpy as np
import pytest

from hydrocascade import cli
from hydrocascade import hydraulics as hy
from hydrocascade import linearize as L
from hydrocascade.actuators import A_A, A_B, BETA, STROKE, V_A0, V_B0
from hydrocascade.config import ConfigError, load_config
from hydrocascade.model import Dynamics


@pytest.fixture(scope="module")
def hold():
    """The paper run's loop at 9 s (the middle of the 6-12 s hold) and its linear model."""
    loop = L.hold_loop(load_config(), 9.0, "run")
    return loop, L.linearize(loop=loop)


def _record_run(loop, n, torque=None):
    """q, p_a and the command of the nonlinear loop at the end of each period (restored)."""
    snap = loop.copy_state()
    rows = []

    def rec(lp, i):
        if (i + 1) % lp.N == 0:
            rows.append([lp.d.qpos[lp.qadr][0], lp.plant.p_a[0], lp.crec.state.u[0]])
    try:
        loop.advance(n, torque=torque, record=rec)
    finally:
        loop.restore(snap)
    return np.array(rows)


def test_step_response_matches_small_signal_run(hold):
    """0.01 N m on the shoulder from 9 s: the linear model against the full loop, 200 ms."""
    loop, lm = hold
    n, amp = 200, 0.01
    base = _record_run(loop, n)
    pert = _record_run(loop, n, torque=np.array([amp]))
    d = pert - base
    lin = lm.step("torque[shoulder]", n + 1, amp)
    q_lin = lin[1:, lm.outputs.index("q[shoulder]")]  # state after period k
    pa_lin = lin[1:, lm.outputs.index("p_a[cylinder1]")]
    u_lin = lin[:n, lm.outputs.index("u[cylinder1]")]  # the command of period k
    assert np.max(np.abs(d[:, 0])) > 5e-7  # the arm moved (by about 0.8 urad)
    assert np.max(np.abs(d[:, 0] - q_lin)) < 1e-4 * np.max(np.abs(d[:, 0]))
    assert np.max(np.abs(d[:, 1] - pa_lin)) < 5e-3 * np.max(np.abs(d[:, 1]))
    assert np.max(np.abs(d[:, 2] - u_lin)) < 1e-3 * np.max(np.abs(d[:, 2]))
    # the loop is a linear one only this close to its state: 10x the torque leaves the
    # valve's branch (the spool sits 6.5e-5 V above the overlap) and the two part
    big = _record_run(loop, n, torque=np.array([0.1])) - base
    assert np.max(np.abs(big[:, 0] - 10 * q_lin)) > 0.1 * np.max(np.abs(big[:, 0]))


def test_pieces_match_the_whole_period(hold):
    """A from the pieces (plant_step, cascade_update, mjd_transitionFD) == a central
    difference of one controller period of the nonlinear loop."""
    loop, lm = hold
    snap = loop.copy_state()
    x0 = loop.state()
    scale = loop.scales()

    def period(x):
        loop.restore(snap)
        loop.set_state(x)
        loop.advance(1)
        return loop.state()

    J = np.zeros((x0.size, x0.size))
    try:
        if loop.second:
            # the stroke's rate is (y - y_last) / dt: a step in q or y_last of 1e-5 of its
            # scale moves it by a third of the arm's creep in the hold and reaches the
            # friction's kink; the steps shrink until two agree (and stop before round-off)
            names = loop.names()
            J = L._jacobian(period, x0, scale, loop.scales(steps=False), names, names,
                            "period", grow=L._GROW)
        else:
            for j in range(x0.size):
                xp, xm = x0.copy(), x0.copy()
                xp[j] += 1e-5 * scale[j]
                xm[j] -= 1e-5 * scale[j]
                J[:, j] = (period(xp) - period(xm)) / (xp[j] - xm[j])
    finally:
        loop.restore(snap)
    assert lm.states == loop.names()  # nothing pruned at this point
    tol = 2e-3 * np.abs(J) + 1e-6 * scale[:, None] / scale[None, :]
    assert np.all(np.abs(lm.A - J) <= tol)


def test_hold_of_the_paper_run(hold):
    """Stable, one neutral mode (the bristles' anchor), the 3.2 s decay of the hold error
    (measured in the run: 1.44e-4 rad at 6.5 s, 2.70e-5 rad at 11.9 s), the force loop."""
    _, lm = hold
    ev = lm.eigenvalues()
    assert lm.stable and sum(e["neutral"] for e in ev) == 1
    slow = [e for e in ev if not e["neutral"]][0]
    assert 3.0 < slow["time_constant_s"] < 3.5
    assert slow["states"][0][0] == "z_hat[cylinder1]"
    m = lm.margins()[0]
    assert 15.0 < m["phase_margin_deg"] < 25.0 and 35.0 < m["gain_crossover_hz"] < 50.0


def test_oil_spring_mode_at_the_hydraulic_natural_frequency():
    """Valve closed, friction off: the arm on its oil springs,
    f = sqrt(beta (A_a^2/V_a + A_b^2/V_b) / m_eff) / 2 pi, m_eff = H / J-bar^2."""
    loop = L.hold_loop(load_config(), 9.0, "equilibrium")
    lm = L.linearize(loop=loop, valve="closed", friction="off")
    # (the second-order coupling's memory of the last step adds modes that decay within a
    # step, |z| < 0.01: not the arm's)
    osc = [e for e in lm.eigenvalues() if e["frequency_hz"] and e["z"][1] > 0
           and e["abs"] > 0.1]
    assert len(osc) == 1
    mujoco.mj_forward(loop.m, loop.d)
    c = loop.plant.cyl[0]
    y = loop.arm.y(loop.d)[0]
    V_a, V_b = hy.chamber_volumes(y, c[A_A], c[A_B], c[STROKE], c[V_A0], c[V_B0])
    k_h = c[BETA] * (c[A_A] ** 2 / V_a + c[A_B] ** 2 / V_b)
    dyn = Dynamics(loop.arm)
    dyn.set_state(loop.d.qpos[loop.qadr], np.zeros(1))
    m_eff = dyn.inertia()[0, 0] / dyn.jbar()[0, 0] ** 2
    f_h = math.sqrt(k_h / m_eff) / (2 * math.pi)
    assert osc[0]["frequency_hz"] == pytest.approx(f_h, rel=0.01)  # 15.355 vs 15.364 Hz
    assert osc[0]["damping"] < 0.05
    # with elastic bristles in parallel: sqrt((k_h + sigma0) / m_eff)
    lm2 = L.linearize(loop=loop, valve="closed", friction="presliding", direction="mean")
    osc2 = [e for e in lm2.eigenvalues() if e["frequency_hz"] and e["z"][1] > 0
            and e["abs"] > 0.1]
    f_p = math.sqrt((k_h + 0.5e6) / m_eff) / (2 * math.pi)
    assert osc2[0]["frequency_hz"] == pytest.approx(f_p, rel=0.01)


def test_spool_lag_decides_the_k_obs_boundary():
    """The gain map's boundary (K_obs = 10 converges, 20 cycles, at lambda = 40, K_D = 300),
    and without the 5 ms lag K_obs = 20 is stable (the map's rerun converges too)."""
    def radius(k_obs, lag=None):
        cfg = load_config(overrides=[f"controller.gains.K_obs={k_obs}"])
        return L.linearize(cfg, 21.0, source="equilibrium", valve="open",
                           friction="presliding", spool_lag=lag).decay_radius
    assert radius(10) < 1.0 < radius(20)
    assert radius(20, lag=0.0) < 1.0


def test_free_elbow():
    """paper-2dof: the paper's K_P = K_D = 300 unstable (cylinder 2's force loop), without
    the lag stable; the rig's K_P = 60, K_D = 200 stable, its elbow loop with more phase
    margin than the former K_P = 100 (which oscillates through the first motion)."""
    def model(kp, kd, lag=None):
        cfg = load_config(overrides=["rig=paper-2dof", f"controller.gains.K_P={kp}",
                                     f"controller.gains.K_D={kd}"])
        return L.linearize(cfg, 9.0, source="equilibrium", valve="open",
                           friction="presliding", spool_lag=lag)
    bad = model(300, 300)
    assert not bad.stable
    top = bad.eigenvalues()[0]
    assert any(s.endswith("[cylinder2]") for s, _ in top["states"])
    assert model(300, 300, lag=0.0).stable
    rig, former = model(60, 200), model(100, 200)
    assert rig.stable and former.stable
    pm = [m.margins()[1]["phase_margin_deg"] for m in (rig, former)]
    assert 4.0 < pm[0] < 9.0 and 0.0 < pm[1] < 2.0  # 6.2 and 1.1 deg
    assert load_config(overrides=["rig=paper-2dof"]).controller.gains.K_P == 60.0


FIRST_ORDER = ["simulation.coupling=first_order", "simulation.timestep=1.25e-4",
               "simulation.hydraulic_substeps=1"]


def test_first_order_loop_of_the_gain_map():
    """The loop of docs/linearization.md sections 4-8 (the first-order coupling at 125 us):
    the hold's modes and margin as printed there, the state without the coupling's memory."""
    lm = L.linearize(load_config(overrides=FIRST_ORDER), 9.0)
    assert lm.point["coupling"] == "first_order" and lm.parts["N"] == 8
    assert not any(n.startswith(("qvel_prev", "y_last", "f_L_last")) for n in lm.states)
    slow = [e for e in lm.eigenvalues() if not e["neutral"]][0]
    assert slow["time_constant_s"] == pytest.approx(3.231, abs=0.002)
    m = lm.margins()[0]
    assert m["phase_margin_deg"] == pytest.approx(20.0, abs=0.1)
    assert m["gain_crossover_hz"] == pytest.approx(42.2, abs=0.1)


@pytest.mark.parametrize("over", [[], FIRST_ORDER], ids=["second_order", "first_order"])
def test_hold_loop_advance_is_the_compiled_loop(over):
    """HoldLoop.advance from a run's state at 9 s continues exactly as the compiled loop
    of a run to 9.2 s (its kernels in its order; the Python-side MuJoCo calls the same)."""
    loop = L.hold_loop(load_config(overrides=over), 9.0, "run")
    loop.advance(200)
    cfg = load_config(overrides=over + ["simulation.duration=9.2"])
    from hydrocascade.sim import Simulation

    sim = Simulation(cfg)
    assert sim.run().status == "ok"
    np.testing.assert_allclose(loop.d.qpos, sim.d.qpos, rtol=0, atol=1e-13)
    np.testing.assert_allclose(loop.plant.p_a, sim.actuators.p_a, rtol=1e-12)
    np.testing.assert_allclose(loop.crec.state.u, sim.controller.record.state.u, rtol=0,
                               atol=1e-9)


def test_margins_agree_with_python_control():
    control = pytest.importorskip("control")
    lm = L.linearize(load_config(), 9.0, source="equilibrium", valve="open",
                     friction="presliding")
    A, B, C = lm.valve_loop(0)
    ours = lm.margins()[0]
    with warnings.catch_warnings():  # its fallback to the frequency response: what we use
        warnings.simplefilter("ignore", UserWarning)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(
            control.ss(A, B.reshape(-1, 1), -C.reshape(1, -1), 0, lm.dt), returnall=True)
    k = int(np.argmin(np.abs(np.asarray(wgc) / (2 * np.pi) - ours["gain_crossover_hz"])))
    assert pm[k] == pytest.approx(ours["phase_margin_deg"], abs=0.1)
    k = int(np.argmin(np.abs(np.asarray(wpc) / (2 * np.pi) - ours["phase_crossover_hz"])))
    assert gm[k] == pytest.approx(ours["gain_margin"], rel=1e-3)
    sc = lm.to_control()
    assert sc.nstates == len(lm.states) and sc.dt == lm.dt


def test_discontinuity_is_reported():
    """At the exact equilibrium the dead-zone inverse jumps at x = 0: the actual valve is
    not differentiable there, and the error names the choices."""
    with pytest.raises(ConfigError, match="valve open\\|closed"):
        L.linearize(load_config(), 9.0, source="equilibrium")
    with pytest.raises(ConfigError, match="not in a hold"):
        L.hold_loop(load_config(), 3.0, "equilibrium")


def test_describing_function_limits():
    """N of the valve chain: the ideal inverse without lag cancels the overlap (N = the
    hold's average over the physics steps); with the 5 ms lag a small demand never opens
    the valve at 40 Hz (N = 0), a large one sees the lag."""
    lm = L.linearize(load_config(), 9.0, source="equilibrium", valve="open",
                     friction="presliding")
    lm0 = L.linearize(load_config(), 9.0, source="equilibrium", valve="open",
                      friction="presliding", spool_lag=0.0)
    dt, N = lm.parts["physics_dt"], lm.parts["N"]
    w = 2 * math.pi * 20.0
    hold_avg = np.mean(np.exp(-1j * w * dt * np.arange(N)))
    for a in (0.05, 0.5):
        assert abs(L.valve_describing_function(lm0, a, w) - hold_avg) < 2e-3
    assert L.valve_describing_function(lm, 1e-3, 2 * math.pi * 40.0) == 0.0
    w = 2 * math.pi * 5.0
    lag = np.mean(np.exp(-1j * w * dt * np.arange(N))) / (1 + 1j * w * 5e-3)
    assert abs(L.valve_describing_function(lm, 0.9, w) - lag) < 0.02


def test_linearize_json_at_the_paper_hold(capsys):
    """`hydrocascade linearize --json`: the paper run's state at 9 s, the model."""
    assert cli.main(["linearize", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["point"]["t"] == 9.0 and d["stable"] is True
    n = len(d["states"])
    assert np.array(d["A"]).shape == (n, n)
    assert np.array(d["B"]).shape == (n, len(d["inputs"]))
    assert len(d["eigenvalues"]) == n
    assert d["margins"][0]["cylinder"] == "cylinder1"
    assert d["regime"]["valve"] == "actual"


def test_cli_bad_input(capsys):
    assert cli.main(["linearize", "--source", "equilibrium"]) == 2
    assert "valve open|closed" in capsys.readouterr().err
    assert cli.main(["linearize", "--source", "equilibrium", "--valve", "open",
                     "--friction-load", "12,x"]) == 2
    assert "--friction-load" in capsys.readouterr().err
