"""The cascade controller: convergence without friction, the paper's claim, gains, open loop."""

import math

import numpy as np
import pytest

from hydrocascade.config import ConfigError, load_config
from hydrocascade.gains import evaluate
from hydrocascade.sim import Simulation

IDEAL_PLANT = ["friction.enabled=false", "valve.deadzone_lower=0.0", "valve.deadzone_upper=0.0"]
SHORT = ["trajectory.t_move=2.0", "trajectory.t_hold=3.0", "trajectory.t_return=5.0",
         "simulation.duration=7.0"]


def phases(res):
    return res.metrics["joints"]["shoulder"]["phases"]


def test_without_friction_and_dead_zone_tracking_converges_to_a_small_residual():
    res = Simulation(load_config(overrides=IDEAL_PLANT + SHORT)).run(keep_history=True)
    assert res.status == "ok"
    t = res.history["time"]
    e = np.abs(res.history["/arm/state"]["q_error"][:, 0])
    # while moving the error stays below 1e-4 rad (0.006 deg) ...
    assert phases(res)["motion"]["max_abs_error"] < 1e-4
    # ... and after the motion it decays: the last half second is 100x below the motion peak
    late = e[t > 6.5]
    assert late.max() < 0.01 * e[t < 5.0].max()
    assert late.max() < 1e-7
    # the force loop tracks f_Hd within 1 % of the 627 N static load (converged peak:
    # 5.15 N, at the jerk peak of the return; docs/timestep.md)
    c, s = res.history["/cylinder/state"], res.history["/controller/state"]
    f_err = np.abs(c["f_hydraulic"][:, 0] - s["f_hydraulic_desired"][:, 0])
    assert np.max(f_err[t > 0.01]) < 0.01 * 627.3


def test_two_joint_form_of_slotine_li_on_the_free_arm():
    """Elbow driven by its own cylinder: both joints converge (C(q, qdot) qdot_r for n = 2).

    With an ideal valve (no spool lag). With the rig's 5 ms spool lag the elbow's force loop
    at the paper's K_P = 300 1/s (tuned for actuator 1) settles in a limit cycle of a few
    mrad: the lag is outside the controller's model (docs/controller.md).
    """
    res = Simulation(load_config(overrides=IDEAL_PLANT + SHORT + [
        "arm.elbow_locked=false", "arm.elbow_angle=0.9",
        "valve.spool_time_constant=0.0"])).run(keep_history=True)
    assert res.status == "ok"
    e = np.abs(res.history["/arm/state"]["q_error"])
    t = res.history["time"]
    assert e.shape[1] == 2
    assert np.max(e[:, 0]) < 2e-5 and np.max(e[:, 1]) < 2e-5
    assert np.max(e[t > 6.5]) < 1e-7


@pytest.fixture(scope="module")
def paper_runs():
    out = {}
    for comp in (True, False):
        cfg = load_config(overrides=[f"controller.friction_compensation={str(comp).lower()}"])
        out[comp] = Simulation(cfg).run(keep_history=True)
    return out


def test_paper_claim_friction_compensation_shrinks_the_residual(paper_runs):
    """Section 4, Fig. 9: with the observer the tracking error is smaller than without."""
    w, wo = paper_runs[True], paper_runs[False]
    assert w.status == wo.status == "ok"
    jw, jwo = w.metrics["joints"]["shoulder"], wo.metrics["joints"]["shoulder"]
    assert jw["rms_error"] < 0.2 * jwo["rms_error"]
    assert jw["max_abs_error"] < 0.5 * jwo["max_abs_error"]
    for ph in ("motion", "hold", "return", "rest"):
        assert jw["phases"][ph]["rms_error"] < jwo["phases"][ph]["rms_error"], ph
        assert jw["phases"][ph]["max_abs_error"] < jwo["phases"][ph]["max_abs_error"], ph
    # without compensation the arm sticks with a standing error in both holds
    for ph in ("hold", "rest"):
        assert abs(jwo["steady_state_error"][ph]) > 5 * abs(jw["steady_state_error"][ph])


def test_no_compensation_means_zero_friction_estimate(paper_runs):
    s = paper_runs[False].history["/controller/state"]
    assert np.all(s["f_friction_estimate"] == 0.0) and np.all(s["z_estimate"] == 0.0)


def test_estimated_friction_in_the_hold(paper_runs):
    """Fig. 8: in the 6-12 s hold the observer's estimate settles on the friction that
    holds the arm; the estimate tracks the true force, far from the free-sliding level."""
    h = paper_runs[True].history
    t = h["time"]
    sel = (t > 7.0) & (t < 12.0)
    f_hat = h["/controller/state"]["f_friction_estimate"][sel, 0]
    f_true = h["/cylinder/state"]["f_friction"][sel, 0]
    assert np.all(np.isfinite(f_hat))
    assert abs(np.mean(f_hat - f_true)) < 20.0  # N, against F_c = 110 N
    moving = (t > 2.0) & (t < 4.0)
    f_move = h["/controller/state"]["f_friction_estimate"][moving, 0]
    assert np.mean(f_move) > 100.0  # extending: about F_c + sigma2 v


def test_gain_conditions_for_the_paper_gains():
    conds = {(c.name, c.direction): c for c in evaluate(load_config())}
    J = 0.146931  # |J-bar| at q1 = 0.43 (largest along the trajectory)
    s0, s1p = 0.5e6, 127.2
    eq19 = conds[("Eq. 19", "+")]
    assert eq19.holds and eq19.bound == pytest.approx(2 * s0 / (s1p * J), rel=1e-4)
    # Eq. 20 at the reference's peak actuator speed: the paper's K_D = 300 is below the
    # Gershgorin bound for extension, above it for retraction (sigma1 = 49.6)
    eq20p, eq20m = conds[("Eq. 20", "+")], conds[("Eq. 20", "-")]
    v = 0.0135
    a_max = s0 * (2 / math.pi * math.atan(1e4 * v)) * v / 110.0
    assert eq20p.bound == pytest.approx(0.5 * (J * a_max - J * J * 0.01) * s1p, rel=0.02)
    assert not eq20p.holds and eq20m.holds
    # the exact 2x2 block condition that Eq. 19-20 bound holds with a wide margin
    assert conds[("N_2 block positive definite", "+")].holds
    assert conds[("LuGre passivity", "+")].holds and conds[("LuGre passivity", "-")].holds


def _open_loop(extra):
    cfg = load_config(overrides=["controller.kind='open_loop'", "simulation.duration=0.5",
                                 "friction.enabled=true"] + extra)
    return Simulation(cfg).run(keep_history=True)


def test_open_loop_profiles(tmp_path):
    r = _open_loop(["controller.open_loop.profile='steps'", "controller.open_loop.offset=0.0",
                    "controller.open_loop.step_times=[0.1, 0.3]",
                    "controller.open_loop.step_values=[2.0, -3.0]"])
    t, u = r.history["time"], r.history["/cylinder/state"]["valve_command"][:, 0]
    assert np.all(u[t < 0.1] == 0.0) and np.all(u[(t >= 0.1) & (t < 0.3)] == 2.0)
    assert np.all(u[t >= 0.3] == -3.0)
    # the arm moves: up for +2 V (beyond the 1.1 V overlap), then down
    q = r.history["/arm/state"]["q"][:, 0]
    assert q[np.searchsorted(t, 0.3)] > q[0] and q[-1] < q[np.searchsorted(t, 0.3)]

    r = _open_loop(["controller.open_loop.profile='sine'", "controller.open_loop.amplitude=3.0",
                    "controller.open_loop.frequency=4.0"])
    t, u = r.history["time"], r.history["/cylinder/state"]["valve_command"][:, 0]
    np.testing.assert_allclose(u, 3.0 * np.sin(2 * np.pi * 4.0 * t), atol=1e-12)

    r = _open_loop(["controller.open_loop.profile='chirp'", "controller.open_loop.amplitude=1.0",
                    "controller.open_loop.frequency=1.0", "controller.open_loop.frequency_end=9.0"])
    t, u = r.history["time"], r.history["/cylinder/state"]["valve_command"][:, 0]
    k = (9.0 - 1.0) / 0.5
    np.testing.assert_allclose(u, np.sin(2 * np.pi * (t + 0.5 * k * t * t)), atol=1e-12)

    csv = tmp_path / "u.csv"
    csv.write_text("t,u\n0.0,0.0\n0.5,5.0\n")
    r = _open_loop(["controller.open_loop.profile='file'", f"controller.open_loop.file='{csv}'"])
    t, u = r.history["time"], r.history["/cylinder/state"]["valve_command"][:, 0]
    np.testing.assert_allclose(u, 10.0 * t, atol=1e-12)


def test_open_loop_file_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,u\n0.0,abc\n")
    with pytest.raises(ConfigError, match="every row must be numbers"):
        _open_loop(["controller.open_loop.profile='file'", f"controller.open_loop.file='{bad}'"])
    with pytest.raises(ConfigError, match="cannot read"):
        _open_loop(["controller.open_loop.profile='file'",
                    f"controller.open_loop.file='{tmp_path / 'none.csv'}'"])


def test_model_error_reaches_only_the_controller():
    cfg = load_config(overrides=["controller.model_error.arm.link2.mass=12.0",
                                 "simulation.duration=0.2"])
    sim = Simulation(cfg)
    # the plant keeps 10 kg; the controller's own model believes 12 kg
    assert sim.arm.model.body("link2").mass[0] == pytest.approx(10.0)
    assert sim.controller.arm.model.body("link2").mass[0] == pytest.approx(12.0)
    assert sim.controller.arm.model is not sim.arm.model
