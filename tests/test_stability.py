"""The stability monitor (hydrocascade.stability, docs/stability.md) against the paper's
appendix A built independently in numpy, and its report on the paper runs and on runs
where an assumption of the proof is known to fail."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hydrocascade import friction as fr
from hydrocascade.config import controller_model_config, load_config
from hydrocascade.controller import _W_YDOT, CascadeController, Measurement
from hydrocascade.model import Dynamics, build_model
from hydrocascade.sim import Simulation
from hydrocascade.stability import (
    lyapunov_parts,
    row_causes,
    smallest_eigenvalue,
    stability_report,
)
from hydrocascade.trajectory import make_trajectory

REPO = Path(__file__).resolve().parents[1]
MONITOR = ("lyapunov_V_mechanical", "lyapunov_V_observer", "lyapunov_V_force",
           "lyapunov_V_mechanical_scaled", "lyapunov_V_observer_scaled",
           "lyapunov_V_force_scaled", "lyapunov_V_rate", "stability_alpha", "stability_D_bar",
           "stability_rho_norm", "stability_residual_bound")


def _run(overrides):
    cfg = load_config(overrides=list(overrides))
    res = Simulation(cfg).run(keep_history=True)
    assert res.status == "ok", res.reason
    return cfg, res


@pytest.fixture(scope="module")
def paper_runs():
    """The paper's experiment, 24 s with and without compensation (in memory)."""
    return {on: _run([f"controller.friction_compensation={'true' if on else 'false'}"])
            for on in (True, False)}


# ------------------------------------------------------------------- N_2 in numpy
def _friction_set(cfg, v):
    s = cfg.friction.plus if v >= 0 else cfg.friction.minus
    z_ba = s.breakaway_ratio * s.F_c / s.sigma0
    return s, z_ba


def n2_numpy(cfg, J, z_hat, ydot, compensate=True):
    """N_2 of Eq. A15 (order s0, e, z~, f~) from the gains, J-bar (n_c, n_j), z hat and ydot,
    with A-hat of Eq. 13; the controller's friction model (no pressure dependence)."""
    g = cfg.controller.gains
    nc, nj = J.shape
    s0 = np.empty(nc)
    s1 = np.empty(nc)
    a_hat = np.zeros(nc)
    for i in range(nc):
        s, z_ba = _friction_set(cfg, ydot[i])
        s0[i], s1[i] = s.sigma0, s.sigma1
        gss = s.F_c + (s.F_s - s.F_c) * np.exp(-(ydot[i] / s.v_s) ** 2)
        m = 2.0 / np.pi * np.arctan(g.k_v * ydot[i])
        alpha_hat = fr.dupont_alpha(z_hat[i], ydot[i], z_ba, gss / s.sigma0)
        a_hat[i] = alpha_hat * s.sigma0 * m * ydot[i] / gss if compensate else 0.0
    return n2_from(g, J, s0, s1, a_hat)


def n2_from(g, J, s0, s1, a_hat):
    """Eq. A15 as block matrices."""
    nc, nj = J.shape
    S1, S0, A = np.diag(s1), np.diag(s0), np.diag(a_hat)
    Z = np.zeros
    top = np.hstack([g.K_D * np.eye(nj) + J.T @ S1 @ (g.K_obs * J), Z((nj, nj)),
                     0.5 * J.T @ S1 @ A, Z((nj, nc))])
    mid = np.hstack([Z((nj, nj)), g.K_P1 * g.Lambda * np.eye(nj), Z((nj, nc)), Z((nj, nc))])
    zrow = np.hstack([(0.5 * J.T @ S1 @ A).T, Z((nc, nj)), S0 @ A / g.K_obs, Z((nc, nc))])
    frow = np.hstack([Z((nc, nj)), Z((nc, nj)), Z((nc, nc)), g.K_P * np.eye(nc)])
    return np.vstack([top, mid, zrow, frow])


def test_smallest_eigenvalue_is_numpys():
    rng = np.random.default_rng(7)
    for m in (1, 2, 3, 4, 6, 8):
        for scale in (1.0, 1e6):
            B = rng.normal(size=(m, m))
            A = B @ B.T + np.diag(rng.uniform(0, scale, m))
            want = np.linalg.eigvalsh(A)[0]
            got = smallest_eigenvalue(A.copy(), m)
            assert abs(got - want) <= 1e-12 * np.max(np.abs(A)), (m, scale, got, want)
    # the paper's entries: 300 beside 2.5e9 and a coupling of a few hundred
    A = np.array([[300.0, 381.0], [381.0, 2.5e9]])
    assert smallest_eigenvalue(A.copy(), 2) == pytest.approx(np.linalg.eigvalsh(A)[0],
                                                              rel=1e-12)


def test_n2_matrix_is_eq_a15_for_any_j_bar():
    from hydrocascade.stability import n2_alpha, n2_matrix

    g = load_config().controller.gains
    rng = np.random.default_rng(5)
    for nj, nc in ((1, 1), (2, 2), (3, 3), (2, 3)):
        J = rng.normal(size=(nc, nj)) * 0.1  # a full J-bar: every cylinder moves every joint
        s0, s1 = rng.uniform(1e5, 1e6, nc), rng.uniform(20, 200, nc)
        a_hat = rng.uniform(0, 80, nc)
        want = n2_from(g, J, s0, s1, a_hat)
        m = 2 * nj + 2 * nc
        N, W = np.zeros((m, m)), np.zeros((m, m))
        n2_matrix(g.K_D, g.K_P1, g.Lambda, g.K_P, g.K_obs, J, s0, s1, a_hat, N)
        np.testing.assert_allclose(N, want, rtol=1e-14, atol=0)
        alpha = n2_alpha(N, nj, nc, g.K_obs, W)
        assert abs(alpha - np.linalg.eigvalsh(want)[0]) <= 1e-12 * np.max(np.abs(want))
        # K_obs = 0: z~ is not part of V; alpha of N_2 without its rows
        n2_matrix(g.K_D, g.K_P1, g.Lambda, g.K_P, 0.0, J, s0, s1, a_hat, N)
        keep = [i for i in range(m) if not 2 * nj <= i < 2 * nj + nc]
        red = N[np.ix_(keep, keep)]
        assert np.all(np.isinf(np.diag(N)[2 * nj:2 * nj + nc]))
        assert n2_alpha(N, nj, nc, 0.0, W) == pytest.approx(np.linalg.eigvalsh(red)[0],
                                                            rel=1e-12)


def test_alpha_is_eigvalsh_of_n2_on_the_two_joint_arm():
    """At random states of the free arm, with an observer state outside the break-away
    band: the compiled sample's alpha is numpy's smallest eigenvalue of N_2."""
    cfg = load_config(overrides=["arm.elbow_locked=false"])
    ctrl = CascadeController(cfg, make_trajectory(cfg, 2))
    rng = np.random.default_rng(11)
    positive = 0
    for _ in range(8):
        q = np.array([rng.uniform(0.3, 0.8), rng.uniform(0.8, 1.4)])
        qdot = rng.uniform(-0.3, 0.3, 2)
        meas = Measurement(q, qdot, rng.uniform(15e5, 35e5, 2), rng.uniform(15e5, 35e5, 2))
        ctrl.reset(0.5, meas)
        ctrl.update(0.5, meas)  # J-bar and ydot at this state
        # an observer state on ydot's side, beyond the break-away deflection
        ctrl._z_hat[:] = np.sign(ctrl._work[_W_YDOT, :2]) * 2.8e-4
        ctrl.update(0.5, meas)
        tel = ctrl.telemetry
        N = n2_numpy(cfg, ctrl._J.copy(), tel.z_estimate.copy(), ctrl._work[_W_YDOT, :2].copy())
        assert N.shape == (8, 8) and np.count_nonzero(N[:2, 4:6]) == 2
        want = np.linalg.eigvalsh(N)[0]
        got = float(tel.stability_alpha[0])
        assert abs(got - want) <= 1e-12 * np.max(np.abs(N)), (got, want)
        positive += got > 0
    assert positive >= 4  # most states had A-hat > 0 (alpha = 0 needs A-hat = 0)


def test_alpha_is_eigvalsh_of_n2_at_logged_samples(paper_runs):
    """At logged samples of the paper run (motion and hold), N_2 rebuilt from the log:
    J-bar from the controller's model at the measured q, z hat, and the stroke velocity
    the sample saw, J-bar times the measured qdot (the velocity at the sample's time; the
    log's ydot is MuJoCo's mean over the last step). Where alpha is K_P the z~ block does
    not decide it, so every sample with 0 < alpha < K_P is compared too."""
    cfg, res = paper_runs[True]
    h = res.history
    ct = h["/controller/state"]
    dyn = Dynamics(build_model(controller_model_config(cfg)))
    alpha = ct["stability_alpha"]
    K_P = cfg.controller.gains.K_P
    between = np.flatnonzero((alpha > 0) & (alpha < K_P * (1 - 1e-9)))
    assert between.size >= 8, between.size
    rows = [int(np.argmax(alpha)), 1500, 2999, 4500, 7000, 9000, 13500, 20000]
    rows += list(np.flatnonzero(alpha > 0)[::3000][:4]) + list(between)
    compared = 0
    for k in rows:
        dyn.set_state(ct["measured_q"][k], ct["measured_qdot"][k])
        J = dyn.jbar()
        N = n2_numpy(cfg, J, ct["z_estimate"][k], J @ ct["measured_qdot"][k])
        want = np.linalg.eigvalsh(N)[0]
        assert abs(alpha[k] - want) <= 1e-9 * np.max(np.abs(N)), (k, alpha[k], want)
        compared += 0 < alpha[k] < K_P * (1 - 1e-9)
    assert compared == between.size


# ------------------------------------------------------------------- V and its parts
def test_lyapunov_parts_are_the_paper_terms():
    rng = np.random.default_rng(3)
    H = np.array([[2.0, 0.3], [0.3, 1.1]])
    s0, e = rng.normal(size=2), rng.normal(size=2) * 1e-3
    z, zh, fh, fhd, sig = (rng.normal(size=2) * 1e-4, rng.normal(size=2) * 1e-4,
                           rng.normal(size=2) * 100, rng.normal(size=2) * 100,
                           np.array([5e5, 4e5]))
    mech, obs, force = lyapunov_parts(H, s0, e, z, zh, fh, fhd, 20.0, 0.01, sig)
    assert mech == pytest.approx(0.5 * s0 @ H @ s0 + 0.5 * 20.0 * e @ e, rel=1e-14)
    assert obs == pytest.approx(0.5 * np.sum(sig * (z - zh) ** 2) / 0.01, rel=1e-14)
    assert force == pytest.approx(0.5 * np.sum((fh - fhd) ** 2), rel=1e-14)
    assert lyapunov_parts(H, s0, e, z, zh, fh, fhd, 20.0, 0.0, sig)[1] == 0.0


def test_logged_parts_sum_to_v(paper_runs):
    for on in (True, False):
        ct = paper_runs[on][1].history["/controller/state"]
        V = ct["lyapunov_V"]
        parts = (ct["lyapunov_V_mechanical"] + ct["lyapunov_V_force"]) + \
            ct["lyapunov_V_observer"]
        assert np.array_equal(parts, V)  # the kernel's order: exactly
        assert np.all(ct["lyapunov_V_mechanical"] >= 0) and np.all(ct["lyapunov_V_observer"] >= 0)
        assert np.max(V) > 0
        # the scaled parts are the parts times one constant each
        for p in ("mechanical", "observer", "force"):
            raw, scaled = ct[f"lyapunov_V_{p}"], ct[f"lyapunov_V_{p}_scaled"]
            k = int(np.argmax(raw))
            np.testing.assert_allclose(scaled, raw * (scaled[k] / raw[k]), rtol=1e-12,
                                       atol=0)
        # dV/dt is the backward difference of V (0 at the first row)
        t = paper_runs[on][1].history["time"]
        rate = ct["lyapunov_V_rate"]
        assert rate[0] == 0.0
        np.testing.assert_allclose(rate[1:], np.diff(V) / np.diff(t), rtol=1e-9,
                                   atol=1e-9 * np.max(np.abs(rate)))


def test_scaled_parts_are_one_at_a_static_friction_force(paper_runs):
    """The force part scaled is (f~ / F_s)^2; without compensation the mechanical part,
    scaled, sits near 1 in the holds (the standing error the static friction causes)."""
    cfg, res = paper_runs[True]
    h = res.history
    f_err = h["/cylinder/state"]["f_hydraulic"][:, 0] - \
        h["/controller/state"]["f_hydraulic_desired"][:, 0]
    F_s = max(cfg.friction.plus.F_s, cfg.friction.minus.F_s)
    np.testing.assert_allclose(h["/controller/state"]["lyapunov_V_force_scaled"],
                               (f_err / F_s) ** 2, rtol=1e-9, atol=1e-300)
    _, res0 = paper_runs[False]
    t = res0.history["time"]
    hold = (t > 10.0) & (t < 12.0)
    mech = res0.history["/controller/state"]["lyapunov_V_mechanical_scaled"][hold]
    assert 0.4 < np.median(mech) < 2.0, np.median(mech)


# ------------------------------------------------------------------- the report
def test_the_residual_set_on_the_paper_runs(paper_runs):
    """In each phase the error stays inside the set, or the report names the failed
    assumption; what fails where is what the monitor measured (docs/stability.md)."""
    reports = {}
    for on in (True, False):
        cfg, res = paper_runs[on]
        h = res.history
        rep = stability_report(h["time"], h, res.cylinder_names, cfg)
        reports[on] = rep
        assert set(rep["phases"]) == {"motion", "hold", "return", "rest"}
        for name, ph in rep["phases"].items():
            assert ph["samples"] == 6000
            assert ph["inside"] or ph["failed"], (on, name)
            if ph["failure_fraction"] > 0:
                assert ph["failed"], (on, name)
            # the causes are shares of the failure rows
            assert all(0.0 <= v <= 1.0 for v in ph["causes"].values())
    rep = reports[True]
    for name in ("motion", "return"):
        ph = rep["phases"][name]
        assert ph["alpha_max"] > 0 and ph["bound_min"] is not None
        assert ph["inside_fraction"] == 1.0
        assert "spool_lag" in ph["failed"]  # the lag dominates the force error in motion
        assert ph["V_rose_fraction"] > 0.3
    # the probe sees the velocity the controller's sample saw (the velocity at t_k), so
    # alpha and D-bar describe one state: wherever the set is finite the error is inside
    cfg, res = paper_runs[True]
    h = res.history
    ct = h["/controller/state"]
    bound = ct["stability_residual_bound"]
    e = np.abs(h["/arm/state"]["q_error"][:, 0])
    assert np.count_nonzero(bound >= 0) > 1000
    assert not np.any((bound >= 0) & (e > bound))
    assert sum(ph["outside_samples"] for ph in rep["phases"].values()) == 0
    # V's mechanical part is that of the measured velocity (ideal sensors, a sample at
    # every row), not of MuJoCo's qvel, the mean over the step before
    arm = h["/arm/state"]
    s0 = (ct["measured_qdot"][:, 0] - arm["qdot_desired"][:, 0]) + \
        cfg.controller.gains.Lambda * arm["q_error"][:, 0]
    dyn = Dynamics(build_model(controller_model_config(cfg)))
    dyn.set_state(arm["q"][0], np.zeros(1))
    H = float(dyn.inertia()[0, 0])  # one hinge: a constant inertia
    e1 = arm["q_error"][:, 0]
    np.testing.assert_allclose(ct["lyapunov_V_mechanical"],
                               0.5 * H * s0 ** 2 + 0.5 * cfg.controller.gains.K_P1 * e1 ** 2,
                               rtol=1e-9, atol=1e-18)
    s0_qvel = (arm["qdot"][:, 0] - arm["qdot_desired"][:, 0]) + \
        cfg.controller.gains.Lambda * e1
    assert np.max(np.abs(s0_qvel - s0)) > 0  # the two velocities do differ
    for name in ("hold", "rest"):
        ph = rep["phases"][name]
        assert ph["alpha_zero_fraction"] == 1.0 and ph["inside"]  # no finite set at rest
        assert ph["forbidden_rise_fraction"] == 0.0 and not ph["failed"]
    for name in ("motion", "return"):
        assert "no_compensation" in reports[False]["phases"][name]["failed"]
        assert reports[False]["phases"][name]["alpha_max"] == 0.0


def test_a_lag_free_valve_is_never_blamed():
    cfg, res = _run(["valve.spool_time_constant=0", "simulation.duration=1.5"])
    h = res.history
    causes = row_causes(h["time"], h, res.cylinder_names, cfg)
    assert not np.any(causes["spool_lag"])
    assert not np.any(causes["dead_zone"]) and not np.any(causes["model_error"])
    cfg, res = _run(["simulation.duration=1.5"])
    causes = row_causes(res.history["time"], res.history, res.cylinder_names, cfg)
    assert np.mean(causes["spool_lag"]) > 0.5


def test_a_dead_zone_the_controller_misjudges_is_named():
    cfg, res = _run(["controller.model_error.valve.deadzone_upper=0.4",
                     "simulation.duration=2"])
    h = res.history
    causes = row_causes(h["time"], h, res.cylinder_names, cfg)
    u = h["/cylinder/state"]["valve_command"][:, 0]
    expect = (u > 0.4) & (u <= cfg.valve.deadzone_upper)
    assert np.any(expect)
    assert np.array_equal(causes["dead_zone"], expect)
    assert np.all(causes["model_error"])
    rep = stability_report(h["time"], h, res.cylinder_names, cfg)
    assert "model_error" in rep["phases"]["motion"]["failed"]


def test_analyze_names_valve_saturation(tmp_path, capsys):
    from hydrocascade.cli import main

    out = tmp_path / "sat"
    assert main(["simulate", "--set", "valve.supply_pressure=5e5", "--set",
                 "simulation.duration=3", "--no-rerun", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["analyze", str(out)]) == 0
    text = capsys.readouterr().out
    verdict = [line for line in text.splitlines() if line.startswith("sat: motion:")]
    assert verdict and "valve saturation" in verdict[0], text[-3000:]
    assert main(["analyze", "--json", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    ph = doc[str(out)]["stability"]["phases"]["motion"]
    assert ph["failed"][0] == "valve_saturation" and ph["causes"]["valve_saturation"] > 0.9


def test_the_monitor_without_compilation_gives_the_same_numbers(tmp_path):
    """0.8 s of the paper run: every monitor field with NUMBA_DISABLE_JIT=1 equals the
    compiled loop's, bit for bit."""
    sets = ["simulation.duration=0.8"]
    _, res = _run(sets)
    compiled = np.stack([res.history["/controller/state"][f] for f in MONITOR])
    out = tmp_path / "plain.npy"
    script = ("import numpy as np; from hydrocascade.config import load_config; "
              "from hydrocascade.sim import Simulation; "
              f"r = Simulation(load_config(overrides={sets!r})).run(keep_history=True); "
              f"np.save({str(out)!r}, np.stack([r.history['/controller/state'][f] "
              f"for f in {MONITOR!r}]))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1",
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    guard = "import numba.core.config as c; assert c.DISABLE_JIT; "
    proc = subprocess.run([sys.executable, "-c", guard + script], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    plain = np.load(out)
    assert np.array_equal(plain, compiled)
    assert np.max(compiled[MONITOR.index("stability_alpha")]) > 0
