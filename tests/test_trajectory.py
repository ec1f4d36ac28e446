"""Eq. 22: the rest-to-rest septic, its derivatives, and the printed coefficients' erratum."""

import numpy as np
import pytest

from hydrocascade.config import TrajectoryConfig, load_config
from hydrocascade.trajectory import (
    PaperTrajectory,
    make_trajectory,
    paper_polynomial_as_printed,
    septic,
)


@pytest.fixture
def traj():
    return PaperTrajectory(TrajectoryConfig())


def test_end_points_and_holds(traj):
    assert traj.joint1(0.0) == (0.43, 0.0, 0.0, 0.0)
    q, v, a, j = traj.joint1(6.0)
    assert q == pytest.approx(0.69, abs=1e-15) and v == a == j == 0.0
    assert traj.joint1(9.0)[0] == 0.69
    assert traj.joint1(18.0)[0] == pytest.approx(0.43, abs=1e-15)
    assert traj.joint1(23.0) == (0.43, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_derivatives_match_finite_differences(traj, k):
    h = 1e-5
    for t in np.linspace(0.05, 23.9, 60):
        lo, hi = traj.joint1(t - h), traj.joint1(t + h)
        fd = (hi[k - 1] - lo[k - 1]) / (2 * h)
        assert traj.joint1(t)[k] == pytest.approx(fd, rel=1e-5, abs=1e-7)


def test_continuous_up_to_jerk_at_every_junction(traj):
    for tj in (6.0, 12.0, 18.0):
        lo, hi = np.array(traj.joint1(tj - 1e-9)), np.array(traj.joint1(tj + 1e-9))
        np.testing.assert_allclose(lo, hi, atol=1e-6)


def test_printed_coefficients_are_the_septic_rounded():
    """Erratum E1: the printed polynomial rounds 0.26 (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7)."""
    dq, T = 0.26, 6.0
    exact = np.array([35, -84, 70, -20]) * dq / T ** np.array([4, 5, 6, 7]) * 1e3
    printed = np.array([7.0, -2.8, 0.4, -0.02])
    np.testing.assert_allclose(exact, printed, rtol=0.08)
    # taken literally it overshoots to 0.793 rad and still moves at t = 6 s
    assert 0.43 + paper_polynomial_as_printed(6.0) == pytest.approx(0.79288, abs=1e-5)
    assert septic(1.0) == (1.0, 0.0, 0.0, 0.0)


def test_peak_velocity(traj):
    ts = np.linspace(0, 24, 24001)
    v = np.array([traj.joint1(t)[1] for t in ts])
    assert np.max(np.abs(v)) == pytest.approx(traj.peak_velocity(), rel=1e-6)
    assert traj.peak_velocity() == pytest.approx(2.1875 * 0.26 / 6)


def test_other_joints_hold():
    tr = PaperTrajectory(TrajectoryConfig(), hold=(1.2,))
    out = tr.evaluate(3.0)
    assert out.shape == (4, 2)
    assert out[0, 1] == 1.2 and np.all(out[1:, 1] == 0.0)


def test_pin_length_is_the_mount_geometry_everywhere():
    """The law of cosines of cylinder 1's mount: MuJoCo's pin length, and every y(q1)."""
    import math

    from hydrocascade.config import load_config
    from hydrocascade.identification import y_of_q
    from hydrocascade.model import Dynamics, build_model
    from hydrocascade.trajectory import make_trajectory, pin_length

    cfg = load_config(overrides=["trajectory.kind=cylinder_velocity"])
    m1 = cfg.arm.mount1
    a, b = m1.base_distance, m1.eye_distance
    assert pin_length(3.0, 4.0, math.pi / 2) == 5.0
    assert pin_length(0.3, 0.3, 0.0) == 0.0  # clamped at 0, never NaN
    dyn = Dynamics(build_model(cfg))
    traj = make_trajectory(cfg)
    for q in np.linspace(-0.2, 1.0, 13):
        dyn.set_state(np.array([q]), np.zeros(1))
        y = pin_length(a, b, q - m1.base_angle) - m1.l_min
        assert dyn.y()[0] == pytest.approx(y, abs=1e-12)  # MuJoCo's tendon length
        assert traj.y_of_q(q) == y_of_q(cfg, q) == y  # the same expression, bit for bit


def test_evaluate_many_is_evaluate_at_each_time():
    """The reference at many times in one compiled call, for every kind of reference."""
    for over in ([], ["trajectory.kind=\"cylinder_sine\""],
                 ["trajectory.kind=\"cylinder_velocity\""]):
        cfg = load_config(overrides=over)
        traj = make_trajectory(cfg, 2)
        times = np.linspace(-1.0, 30.0, 97)
        many = traj.evaluate_many(times)
        assert many.shape == (97, 4, 2)
        for k, t in enumerate(times):
            np.testing.assert_array_equal(many[k], traj.evaluate(t))
