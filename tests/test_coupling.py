"""The coupling of the plant to MuJoCo's step (``simulation.coupling``, docs/timestep.md).

The second-order coupling against the closed loop integrated as one ODE by solve_ivp
(``scripts/ivp_reference.py``): second order in open loop through break-away, dead-zone
crossings and reversals, the sensors' velocity at the sample time, and the paper
experiment within 1 % of the converged values at the default step. The first-order
coupling stays the former loop, bit for bit.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from hydrocascade.actuators import OUT_FF, OUT_FH, OUT_FL, Actuators, plant_commit, plant_step
from hydrocascade.config import load_config
from hydrocascade.controller import Measurement
from hydrocascade.sim import Simulation

ROOT = Path(__file__).resolve().parents[1]
# a 3 V, 2 Hz valve command played open loop: the piston breaks away from stiction, the
# spool crosses both edges of the dead zone and the motion reverses, twice a second
SINE = ["controller.kind='open_loop'", "controller.open_loop.profile='sine'",
        "controller.open_loop.amplitude=3.0", "controller.open_loop.frequency=2.0",
        "simulation.duration=0.6"]


def _ivp_reference():
    spec = importlib.util.spec_from_file_location("ivp_reference",
                                                  ROOT / "scripts" / "ivp_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def sine_reference():
    """q and qdot at the 1 kHz samples of the open-loop run, by solve_ivp at rtol 1e-10."""
    from scipy.integrate import solve_ivp

    ivp = _ivp_reference()
    cfg = load_config(overrides=SINE)
    sim, rhs, s, u_hold = ivp.build(cfg)
    T = 1.0 / cfg.controller.rate
    n = int(round(cfg.simulation.duration / T))
    atol = np.array([1e-9, 1e-8, 1.0, 1.0, 1e-7, 1e-12]) * 1e-4
    meas = Measurement(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    out = np.zeros((n, 2))
    for k in range(n):
        meas.q[0], meas.qdot[0], meas.p_a[0], meas.p_b[0] = s[0], s[1], s[2], s[3]
        u_hold[:] = sim.controller.update(k * T, meas)
        out[k] = s[:2]
        s = solve_ivp(rhs, (k * T, (k + 1) * T), s, method="LSODA", rtol=1e-10,
                      atol=atol).y[:, -1]
    return out


def _sine_run(dt: float, nsub: int, coupling: str):
    cfg = load_config(overrides=SINE + [f"simulation.coupling='{coupling}'"])
    cfg.simulation.timestep, cfg.simulation.hydraulic_substeps = dt, nsub
    h = Simulation(cfg).run(keep_history=True, pipeline=False).history
    return h["/arm/state"]["q"][:, 0], h["/controller/state"]["measured_qdot"][:, 0]


def test_second_order_coupling_converges_at_second_order_through_the_events(sine_reference):
    ref_q = sine_reference[:, 0]
    err = {}
    for dt in (1e-3, 5e-4, 2.5e-4):
        q, _ = _sine_run(dt, 8, "second_order")
        err[dt] = np.max(np.abs(q - ref_q))
    assert err[1e-3] / err[5e-4] > 3.0 and err[5e-4] / err[2.5e-4] > 3.0, err
    q, _ = _sine_run(1.25e-4, 1, "first_order")  # the former default
    first = np.max(np.abs(q - ref_q))
    # the default step is more than 10x closer to the converged motion than the former one
    assert err[1e-3] < 0.1 * first, (err, first)


def test_the_sensors_measure_the_velocity_at_the_sample_time(sine_reference):
    """MuJoCo's qvel is the mean velocity over the last step, half a step old; the sensors
    get the velocity at the sample: with the second-order coupling 100x closer to it."""
    ref_qd = sine_reference[:, 1]
    _, qd2 = _sine_run(1e-3, 8, "second_order")
    _, qd1 = _sine_run(1e-3, 8, "first_order")  # measures MuJoCo's qvel
    e2, e1 = np.max(np.abs(qd2 - ref_qd)), np.max(np.abs(qd1 - ref_qd))
    assert e2 < 0.01 * e1, (e2, e1)


def test_paper_experiment_within_one_percent_of_the_converged_values():
    """Both modes at the default step, over the run and in every phase, RMS and max: within
    1 % of solve_ivp's values (docs/convergence.json)."""
    refs = json.loads((ROOT / "docs" / "convergence.json").read_text())["reference"]
    for mode, comp in (("compensation", True), ("no compensation", False)):
        cfg = load_config(overrides=[f"controller.friction_compensation={str(comp).lower()}"])
        j = Simulation(cfg).run(pipeline=False).metrics["joints"]["shoulder"]
        ref = refs[mode]
        assert j["rms_error"] == pytest.approx(ref["rms"], rel=0.01), mode
        assert j["max_abs_error"] == pytest.approx(ref["max"], rel=0.01), mode
        for p, v in ref["phases"].items():
            assert j["phases"][p]["rms_error"] == pytest.approx(v["rms"], rel=0.01), (mode, p)
            assert j["phases"][p]["max_abs_error"] == pytest.approx(v["max"], rel=0.01), (
                mode, p)


def test_first_order_coupling_is_the_former_loop_bit_for_bit():
    """simulation.coupling = 'first_order' at the former default (125 us, 1 sub-step) gives
    the former numbers exactly: the RMS summed as the former accumulator summed it (numpy's
    sum over each block of 100 rows, block by block; the metrics now sum row by row, which
    rounds differently in the last digits) and the largest error."""
    cfg = load_config(overrides=["simulation.coupling='first_order'",
                                 "simulation.timestep=1.25e-4",
                                 "simulation.hydraulic_substeps=1"])
    res = Simulation(cfg).run(keep_history=True, pipeline=False)
    e = res.history["/arm/state"]["q_error"][:, 0]
    sq = np.zeros(1)
    for k in range(0, e.shape[0], 100):
        sq += np.sum(e[k:k + 100, None] ** 2, axis=0)
    assert float(np.sqrt(sq[0] / e.shape[0])) == 0.00016015928851068807
    j = res.metrics["joints"]["shoulder"]
    assert j["max_abs_error"] == 0.0006879883616415228
    assert j["rms_error"] == pytest.approx(0.00016015928851068807, rel=1e-13)


@pytest.mark.parametrize("nsub", [1, 3, 8])
def test_second_order_step_of_a_plant_at_rest_applies_its_force(nsub):
    """Valve closed, piston at rest: every step applies f_H - sigma0 z exactly (the hat-
    weighted mean of a constant force is that force) and the state stays where it is."""
    cfg = load_config(overrides=[f"simulation.hydraulic_substeps={nsub}"])
    act = Actuators(cfg, 1)
    y = np.array([0.1])
    act.set_state(np.array([25e5]), np.array([25e5]), 0.1, 2e-5, y)  # no leakage flow
    f_h = (act.A_a[0] - act.A_b[0]) * 25e5
    f_f = cfg.friction.plus.sigma0 * 2e-5
    for _ in range(5):
        plant_step(y, np.zeros(1), np.array([0.1]), 1e-3, act.record)
        assert act.out[0, OUT_FH] == pytest.approx(f_h, rel=1e-14)
        assert act.out[0, OUT_FF] == pytest.approx(f_f, rel=1e-14)
        assert act.out[0, OUT_FL] == act.out[0, OUT_FH] - act.out[0, OUT_FF]
        plant_commit(act.record)
    assert act.z[0] == 2e-5
    assert act.p_a[0] == pytest.approx(25e5, rel=1e-12)


def test_push_weight_is_the_share_of_the_step_the_window_covers():
    from hydrocascade._loop import push_weight

    dt = 1e-3
    assert push_weight(8.0, dt, 8.0, 8.3) == 1.0
    assert push_weight(7.999, dt, 8.0, 8.3) == 0.0  # the step before the window
    assert push_weight(8.299, dt, 8.0, 8.3) == 1.0 and push_weight(8.3, dt, 8.0, 8.3) == 0.0
    assert push_weight(8.0, dt, 8.0004, 8.3) == pytest.approx(0.6, rel=1e-9)
    assert push_weight(8.3, dt, 8.0, 8.3004) == pytest.approx(0.4, rel=1e-9)
    assert push_weight(8.0, dt, 8.0002, 8.0005) == pytest.approx(0.3, rel=1e-9)
    # the loop's clock rounds: an edge on the step grid up to that is on it
    assert push_weight(8000 * dt, dt, 8.0, 8.3) == 1.0
    assert push_weight(8.0 - 1e-15, dt, 8.0, 8.3) == 1.0


def _pushed(dt, nsub, t0, t1):
    cfg = load_config(None, ["simulation.duration=8.7", "disturbance.joint_force=[20.0]",
                             f"disturbance.t_start={t0}", f"disturbance.t_end={t1}",
                             f"simulation.timestep={dt}",
                             f"simulation.hydraulic_substeps={nsub}"])
    h = Simulation(cfg).run(keep_history=True).history
    return h["time"], h["/arm/state"]["q"][:, 0]


def test_a_push_whose_edges_fall_inside_steps_is_as_accurate_as_one_on_the_grid():
    """A 20 N m push in the hold, 0.3 s long: at the default 1 ms step against a 125 us
    reference, a window from 8.0004 to 8.3004 s (both edges inside 1 ms steps) is tracked
    as closely as one from 8.0 to 8.3 s (the push applied as its mean over each step; held
    for whole steps, the window's edges moved by up to a step and the error grew by a
    third)."""
    err = {}
    for t0, t1 in ((8.0, 8.3), (8.0004, 8.3004)):
        t_ref, q_ref = _pushed(1.25e-4, 8, t0, t1)
        t, q = _pushed(1e-3, 8, t0, t1)
        idx = np.searchsorted(np.round(t_ref, 9), np.round(t, 9))
        assert np.allclose(t_ref[idx], t, atol=1e-9, rtol=0)
        later = t >= 7.9
        err[t0] = float(np.max(np.abs(q[later] - q_ref[idx][later])))
        assert np.ptp(q_ref[t_ref >= 7.9]) > 1e-3  # the push moves the arm (1.7 mrad)
    assert err[8.0004] < 1.1 * err[8.0], err
