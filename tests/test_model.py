"""The arm in MuJoCo against independent truths: geometry, rigid-body dynamics, docs/rig.md."""

import math

import mujoco
import numpy as np
import pytest

from hydrocascade.config import ConfigError, load_config
from hydrocascade.model import Dynamics, build_model, cylinder_kinematics


def law_of_cosines(a, b, angle):
    """Pin length and its derivative d l / d angle for pivots a, b from a joint."""
    l = math.sqrt(a * a + b * b - 2 * a * b * math.cos(angle))
    return l, a * b * math.sin(angle) / l


@pytest.fixture(scope="module")
def free_arm():
    cfg = load_config(overrides=["arm.elbow_locked=false"])
    return cfg, build_model(cfg)


def test_cylinder_strokes_and_moment_arms_equal_the_law_of_cosines(free_arm):
    cfg, arm = free_arm
    dyn = Dynamics(arm)
    m1, m2 = cfg.arm.mount1, cfg.arm.mount2
    for q1 in np.linspace(-0.25, 1.1, 7):
        for q2 in np.linspace(-0.7, 1.15, 7):
            dyn.set_state(np.array([q1, q2]), np.array([0.3, -0.2]))
            y, J = dyn.y(), dyn.jbar()
            l1, dl1 = law_of_cosines(m1.base_distance, m1.eye_distance, q1 - m1.base_angle)
            l2, dl2 = law_of_cosines(m2.a, m2.b, q2 + m2.offset)
            assert y[0] == pytest.approx(l1 - m1.l_min, abs=1e-12)
            assert y[1] == pytest.approx(l2 - m2.l_min, abs=1e-12)
            np.testing.assert_allclose(J, [[dl1, 0.0], [0.0, dl2]], atol=1e-12)
            # dy/dt = J-bar qdot (MuJoCo's actuator velocity)
            np.testing.assert_allclose(dyn.ydot(), J @ [0.3, -0.2], atol=1e-12)


def test_cylinder_kinematics_at_many_poses_equal_the_law_of_cosines(free_arm):
    """The compiled sweep over K poses (one call) against the mount geometry."""
    cfg, arm = free_arm
    m1, m2 = cfg.arm.mount1, cfg.arm.mount2
    q = np.array([[q1, q2] for q1 in np.linspace(-0.25, 1.1, 7)
                  for q2 in np.linspace(-0.7, 1.15, 7)])
    qdot = np.tile([0.3, -0.2], (q.shape[0], 1))
    kin = cylinder_kinematics(arm, q, qdot)
    assert kin.y.shape == (49, 2) and kin.jbar.shape == (49, 2, 2)
    for k, (q1, q2) in enumerate(q):
        l1, dl1 = law_of_cosines(m1.base_distance, m1.eye_distance, q1 - m1.base_angle)
        l2, dl2 = law_of_cosines(m2.a, m2.b, q2 + m2.offset)
        np.testing.assert_allclose(kin.y[k], [l1 - m1.l_min, l2 - m2.l_min], atol=1e-12)
        np.testing.assert_allclose(kin.jbar[k], [[dl1, 0.0], [0.0, dl2]], atol=1e-12)
        np.testing.assert_allclose(kin.ydot[k], [0.3 * dl1, -0.2 * dl2], atol=1e-12)


@pytest.mark.parametrize("rig", ["paper", "paper-2dof", "excavator", "single-cylinder"])
def test_cylinder_kinematics_equal_mujocos_full_position_stage(rig):
    """On every bundled rig, bit for bit what mj_fwdPosition / mj_fwdVelocity and the
    model's accessors give pose by pose (the sweep runs only the stages y and J-bar need)."""
    import json

    arm = build_model(load_config(overrides=[f"rig={json.dumps(rig)}"]))
    rng = np.random.default_rng(3)
    lo, hi = arm.model.jnt_range[:, 0], arm.model.jnt_range[:, 1]
    jid = [int(np.flatnonzero(arm.model.jnt_qposadr == a)[0]) for a in arm.qpos_adr]
    q = rng.uniform(lo[jid], hi[jid], size=(20, arm.n_joints))
    qdot = rng.normal(size=q.shape)
    kin = cylinder_kinematics(arm, q, qdot)
    d = mujoco.MjData(arm.model)
    for k in range(q.shape[0]):
        d.qpos[:] = arm.model.qpos0
        d.qpos[arm.qpos_adr] = q[k]
        d.qvel[:] = 0.0
        d.qvel[arm.dof_adr] = qdot[k]
        mujoco.mj_fwdPosition(arm.model, d)
        mujoco.mj_fwdVelocity(arm.model, d)
        np.testing.assert_array_equal(kin.y[k], arm.y(d))
        np.testing.assert_array_equal(kin.jbar[k], arm.jbar(d))
        np.testing.assert_allclose(kin.ydot[k], arm.ydot(d), rtol=1e-14, atol=1e-15)


def test_rig_md_numbers():
    """docs/rig.md: y1 = 0.1055 m at q1 = 0.43 and 0.1424 m at 0.69; H = 7.32 kg m^2, G = 92 N m."""
    arm = build_model(load_config())
    dyn = Dynamics(arm)
    dyn.set_state(np.array([0.43]), np.zeros(1))
    assert dyn.y()[0] == pytest.approx(0.1055, abs=5e-5)
    assert dyn.inertia()[0, 0] == pytest.approx(7.32, abs=5e-3)
    assert dyn.gravity()[0] == pytest.approx(92.18, abs=0.01)
    # hand computation: 15 g 0.3 cos q + 10 g x_com2, link 2 welded at 1.2 rad
    x2 = 0.6 * math.cos(0.43) + 0.25 * math.cos(0.43 + 1.2)
    assert dyn.gravity()[0] == pytest.approx(9.81 * (15 * 0.3 * math.cos(0.43) + 10 * x2), rel=1e-9)
    i_expected = 15 * 0.6**2 / 3 + 10 * 0.5**2 / 12 + 10 * (
        (0.6 + 0.25 * math.cos(1.2))**2 + (0.25 * math.sin(1.2))**2)
    assert dyn.inertia()[0, 0] == pytest.approx(i_expected, rel=1e-3)  # 1e-4 I_c on the axis
    dyn.set_state(np.array([0.69]), np.zeros(1))
    assert dyn.y()[0] == pytest.approx(0.1424, abs=5e-5)
    # the stroke covers q1 in [-0.30, 1.17] rad
    for q, y in ((-0.3019, 0.0), (1.1711, 0.2)):
        dyn.set_state(np.array([q]), np.zeros(1))
        assert dyn.y()[0] == pytest.approx(y, abs=2e-4)


def test_cylinder2_full_extension_at_q2_1_2(free_arm):
    _, arm = free_arm
    dyn = Dynamics(arm)
    dyn.set_state(np.array([0.4, 1.2]), np.zeros(2))
    assert dyn.y()[1] == pytest.approx(0.2, abs=1e-9)
    dyn.set_state(np.array([0.4, -0.7824]), np.zeros(2))
    assert dyn.y()[1] == pytest.approx(0.0, abs=2e-4)


def christoffel_product(dyn, q, qdot, v, eps=1e-6):
    """C(q, qdot) v from finite differences of H (the Christoffel form)."""
    n = len(q)

    def H(qq):
        dyn.set_state(qq, np.zeros(n))
        return dyn.inertia()
    dH = [(H(q + eps * e) - H(q - eps * e)) / (2 * eps) for e in np.eye(n)]
    C = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            C[i, j] = sum(0.5 * (dH[k][i, j] + dH[j][i, k] - dH[i][j, k]) * qdot[k]
                          for k in range(n))
    return C @ v, C, dH


def test_coriolis_by_polarisation_equals_christoffel_and_is_skew(free_arm):
    _, arm = free_arm
    dyn = Dynamics(arm)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform([-0.2, -0.6], [1.0, 1.1])
        qdot, v = rng.normal(size=2), rng.normal(size=2)
        ref, C, dH = christoffel_product(dyn, q, qdot, v)
        dyn.set_state(q, qdot)
        np.testing.assert_allclose(dyn.coriolis_times(qdot, v), ref, rtol=1e-6, atol=1e-8)
        Hdot = sum(dH[k] * qdot[k] for k in range(2))
        S = Hdot - 2 * C
        np.testing.assert_allclose(S, -S.T, atol=1e-6)  # the property the paper's proof uses
        # C(q, qdot) qdot + G is MuJoCo's bias force
        dyn.set_state(q, qdot)
        bias = dyn.coriolis_times(qdot, qdot) + dyn.gravity()
        d = mujoco.MjData(arm.model)
        d.qpos[:] = q
        d.qvel[:] = qdot
        mujoco.mj_forward(arm.model, d)
        np.testing.assert_allclose(bias, d.qfrc_bias, rtol=1e-9, atol=1e-9)


def test_locked_elbow_is_one_rigid_joint():
    arm = build_model(load_config())
    assert arm.joint_names == ("shoulder",)
    assert arm.cylinder_names == ("cylinder1",)
    assert arm.model.nv == 1 and arm.model.nu == 1


def test_model_missing_parts_named(tmp_path):
    bad = tmp_path / "arm.xml"
    bad.write_text("<mujoco><worldbody><body name='link1'><joint name='shoulder'/>"
                   "<geom name='link1' size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(ConfigError) as e:
        build_model(load_config(overrides=[f"arm.model='{bad}'"]))
    msg = str(e.value)
    for part in ("body 'link2'", "joint 'elbow'", "site 'cylinder1_base'",
                 "spatial tendon 'cylinder1'", "motor actuator 'cylinder2'"):
        assert part in msg
