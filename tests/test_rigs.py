"""Rigs as data: any MJCF with cylinders on straight tendons, per-cylinder parameters,
references for every joint, the initial state, and the errors of a bad rig."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hydrocascade.actuators import FM_VISCOUS, OUT_FF, Actuators, plant_step
from hydrocascade.cli import main
from hydrocascade.config import ConfigError, load_config
from hydrocascade.rigs import bundled_rigs
from hydrocascade.sim import Simulation
from hydrocascade.trajectory import WaypointTrajectory, make_trajectory, septic

HYDROCASCADE = str(Path(sys.executable).with_name("hydrocascade"))


def chain_mjcf(n: int, slide_last: bool = False) -> str:
    """A planar chain of n links (0.4 m, 3 kg each), hinge i about -y at the end of link i-1,
    cylinder i from a pivot 0.12 m below joint i on the body before to 0.15 m along link i.
    ``slide_last``: the last joint is a slide along the link instead (a telescope)."""
    bodies, sites, tendons, motors = "", "", "", ""
    close = ""
    for i in range(1, n + 1):
        parent_x = 0.0 if i == 1 else 0.4
        joint = (f'<joint name="j{i}" type="slide" axis="1 0 0" range="-0.1 0.1"/>'
                 if slide_last and i == n else f'<joint name="j{i}" type="hinge" axis="0 -1 0"/>')
        base = f'<site name="c{i}_base" pos="{parent_x - 0.1:.3f} 0 -0.12"/>'
        if i == 1:
            sites += base
        bodies += (f'<body name="l{i}" pos="{parent_x} 0 0">{joint}'
                   f'<inertial pos="0.2 0 0" mass="3" diaginertia="0.005 0.04 0.04"/>'
                   f'<geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.02"/>'
                   f'<site name="c{i}_eye" pos="0.15 0 0"/>'
                   + (f'<site name="c{i + 1}_base" pos="0.3 0 -0.12"/>' if i < n else ""))
        close += "</body>"
        tendons += (f'<spatial name="c{i}" limited="true" range="0.05 0.6">'
                    f'<site site="c{i}_base"/><site site="c{i}_eye"/></spatial>')
        motors += f'<motor name="c{i}" tendon="c{i}" gear="1" ctrllimited="false"/>'
    return (f'<mujoco model="chain{n}"><option gravity="0 0 -9.81"/>'
            f'<default><geom contype="0" conaffinity="0" density="0"/>'
            f'<site size="0.01"/></default><worldbody>{sites}{bodies}{close}</worldbody>'
            f'<tendon>{tendons}</tendon><actuator>{motors}</actuator></mujoco>')


def chain_rig(tmp_path: Path, n: int, name: str = "chain", edit=None, **kw) -> Path:
    """A rig TOML for :func:`chain_mjcf` (``edit``: a change to its XML): every tendon's end
    stops put the pose q = 0 at mid-stroke (stroke 0.2 m)."""
    import re

    import mujoco

    xml = chain_mjcf(n, **kw)
    xml = edit(xml) if edit else xml
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for t in range(m.ntendon):
        name_t, length = m.tendon(t).name, float(d.ten_length[t])
        xml = re.sub(rf'<spatial name="{name_t}" limited="true" range="[^"]*">',
                     f'<spatial name="{name_t}" limited="true" range="{length - 0.1:.6f} '
                     f'{length + 0.1:.6f}">', xml)
    (tmp_path / f"{name}.xml").write_text(xml)
    rig = tmp_path / f"{name}.toml"
    rig.write_text(f'[rig]\ndescription = "a test chain"\n[arm]\nmodel = "{name}.xml"\n'
                   f'geometry = "mjcf"\n[trajectory]\nkind = "waypoints"\ntimes = [0.0, 1.0]\n'
                   f'points = [{[0.0] * n}, {[0.02] * n}]\n[controller.gains]\nK_D = 100.0\n'
                   f'K_P = 100.0\n')
    return rig


# ------------------------------------------------------------------------- the rig files
def test_bundled_rigs_listed_and_paper_is_the_default(capsys):
    names = [r.name for r in bundled_rigs()]
    assert {"paper", "paper-2dof"} <= set(names)
    assert all(r.description for r in bundled_rigs())
    assert main(["rigs"]) == 0
    out = capsys.readouterr().out
    for n in names:
        assert n in out
    assert load_config(overrides=["rig=paper"]) == load_config()


def test_rig_values_are_defaults_the_configuration_overrides(tmp_path):
    rig = chain_rig(tmp_path, 2)
    cfg = load_config(overrides=[f"rig='{rig}'"])
    assert cfg.arm.geometry == "mjcf" and cfg.controller.gains.K_D == 100.0
    cfg = load_config(overrides=[f"rig='{rig}'", "controller.gains.K_D=50"])
    assert cfg.controller.gains.K_D == 50.0
    # a configuration file naming the rig relative to itself
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "c.toml").write_text('rig = "../chain.toml"\n')
    cfg = load_config(tmp_path / "sub" / "c.toml")
    assert Path(cfg.rig).is_absolute() and cfg.arm.geometry == "mjcf"
    with pytest.raises(ConfigError, match="no such bundled rig"):
        load_config(overrides=["rig=nonesuch"])


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_rigs_with_1_to_4_cylinders_build_and_step(tmp_path, n):
    rig = chain_rig(tmp_path, n)
    cfg = load_config(overrides=[f"rig='{rig}'", "simulation.duration=0.3"])
    sim = Simulation(cfg)
    assert sim.arm.n_joints == n and sim.arm.n_cylinders == n
    res = sim.run(keep_history=True)
    assert res.status == "ok", res.reason
    q = res.history["/arm/state"]["q"]
    assert q.shape[1] == n and np.all(np.isfinite(q))
    # every joint follows its own reference, the cylinders act through the moment arms
    assert np.all(np.abs(res.history["/arm/state"]["q_error"][-1]) < 5e-3)


def test_slide_joint_and_non_diagonal_moment_arms(tmp_path):
    def c2_on_world(xml):  # cylinder 2's base pivot on the world: it spans both joints
        xml = xml.replace('<site name="c2_base" pos="0.3 0 -0.12"/>', "")
        return xml.replace("<worldbody>", '<worldbody><site name="c2_base" pos="0.3 0 -0.12"/>')

    rig = chain_rig(tmp_path, 2, slide_last=True, edit=c2_on_world)
    cfg = load_config(overrides=[f"rig='{rig}'", "simulation.duration=0.2"])
    sim = Simulation(cfg)
    assert sim.arm.joint_kinds == ("hinge", "slide")
    J = sim._truth.jbar()
    assert J.shape == (2, 2) and abs(J[1, 0]) > 1e-3  # cylinder 2 rides on link 1
    assert sim.run().status == "ok"


def test_per_cylinder_parameters_and_double_rod(tmp_path):
    rig = chain_rig(tmp_path, 2)
    cfg = load_config(overrides=[f"rig='{rig}'", "cylinders.c2.cylinder.area_a=4e-4",
                                 "cylinders.c2.cylinder.area_b=4e-4",
                                 "cylinders.c2.valve.k_a=1e-7", "cylinders.c1.friction.model="
                                 "'viscous'"])
    act = Actuators(cfg, ("c1", "c2"))
    assert act.A_a[1] == act.A_b[1] == 4e-4 and act.A_a[0] == pytest.approx(math.pi / 4 * 0.025**2)
    assert act.fmode[0] == FM_VISCOUS
    # the double-rod cylinder is held at the initial pose, the run is at rest
    cfg = load_config(overrides=[f"rig='{rig}'", "cylinders.c2.cylinder.area_a=4e-4",
                                 "cylinders.c2.cylinder.area_b=4e-4", "simulation.duration=0.2"])
    assert Simulation(cfg).run().status == "ok"
    with pytest.raises(ConfigError, match=r"cylinders\.c2\.valve\.k_x"):
        load_config(overrides=[f"rig='{rig}'", "cylinders.c2.valve.k_x=1"])


def test_friction_models_of_the_plant():
    """viscous: f_f = sigma2 v; none: 0; LuGre creeps under a force below break-away where
    LuGre-Dupont holds (Dupont's alpha)."""
    out = {}
    for model in ("none", "viscous", "lugre", "lugre_dupont"):
        cfg = load_config(overrides=[f"friction.model='{model}'"])
        act = Actuators(cfg, 1)
        act.set_state(2e6, 2e6, 0.0, 0.0, np.array([0.1]))
        plant_step(np.array([0.1]), np.array([0.01]), np.zeros(1), 1e-4, act.record)
        out[model] = act.out[0, OUT_FF]
    assert out["none"] == 0.0
    assert out["viscous"] == pytest.approx(cfg.friction.plus.sigma2 * 0.01, rel=1e-15)
    assert out["lugre"] != out["lugre_dupont"]


# ------------------------------------------------------------------------- references
def test_waypoints_reference_is_the_septic_through_each_point():
    times, pts = [0.0, 2.0, 5.0], [[0.1, -0.2], [0.4, -0.2], [0.0, 0.3]]
    tr = WaypointTrajectory(times, pts)
    for t in np.linspace(0.0, 6.0, 61):
        k = 0 if t < 2.0 else (1 if t < 5.0 else None)
        r = tr.evaluate(t)
        if k is None:
            assert np.all(r[0] == pts[-1]) and np.all(r[1:] == 0.0)
            continue
        T = times[k + 1] - times[k]
        p, dp, ddp, _ = septic((t - times[k]) / T)
        dq = np.subtract(pts[k + 1], pts[k])
        np.testing.assert_allclose(r[0], np.add(pts[k], dq * p), rtol=0, atol=1e-15)
        np.testing.assert_allclose(r[1], dq * dp / T, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(r[2], dq * ddp / T**2, rtol=1e-14, atol=1e-15)
    assert [p[0] for p in tr.phases()] == ["move 1", "move 2", "rest"]


def test_csv_reference_equals_waypoints(tmp_path):
    f = tmp_path / "ref.csv"
    f.write_text("# t, q1, q2\nt,q1,q2\n0,0.43,0.2\n6,0.69,0.5\n12,0.69,0.5\n18,0.43,0.2\n")
    a = make_trajectory(load_config(overrides=["rig=paper-2dof"]), 2)
    b = make_trajectory(load_config(overrides=["rig=paper-2dof", "trajectory.kind='csv'",
                                               f"trajectory.file='{f}'"]), 2)
    for t in np.linspace(0, 20, 81):
        assert np.array_equal(a.evaluate(t), b.evaluate(t))


def test_paper_preset_is_eq22_on_waypoints():
    tr = make_trajectory(load_config())
    c = load_config().trajectory
    assert [p[0] for p in tr.phases()] == ["motion", "hold", "return", "rest"]
    q = tr.joint1(3.0)[0]
    assert q == c.q_start + (c.q_end - c.q_start) * septic(0.5)[0]


# ------------------------------------------------------------------------ initial state
def test_initial_offset_and_given_state(tmp_path):
    rig = chain_rig(tmp_path, 2)
    sim = Simulation(load_config(overrides=[f"rig='{rig}'", "initial.q_offset=[0.01, -0.02]"]))
    np.testing.assert_allclose(sim.d.qpos[sim.arm.qpos_adr], [0.01, -0.02], atol=1e-15)
    sim = Simulation(load_config(overrides=[
        f"rig='{rig}'", "initial.mode='given'", "initial.q=[0.02, 0.0]",
        "initial.qdot=[0.1, 0.0]", "initial.p_a=[3e6, 2e6]", "initial.p_b=[1e6, 2e6]",
        "initial.z=[1e-5, 0.0]"]))
    assert sim.d.qvel[sim.arm.dof_adr[0]] == 0.1
    assert list(sim.actuators.p_a) == [3e6, 2e6] and sim.actuators.z[0] == 1e-5
    with pytest.raises(ConfigError, match="initial.q "):
        Simulation(load_config(overrides=[f"rig='{rig}'", "initial.mode='given'",
                                          "initial.q=[0.1]"]))


# --------------------------------------------------------------------------- bad rigs
def _run(tmp_path: Path, *sets: str) -> tuple[int, str]:
    out = tmp_path / "run"
    p = subprocess.run([HYDROCASCADE, "simulate", "--duration", "0.05", "--no-rerun",
                        "--out", str(out), *[a for s in sets for a in ("--set", s)]],
                       capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert not out.exists() or not any(out.iterdir()), "a bad rig wrote files"
    return p.returncode, p.stderr


@pytest.mark.parametrize("case, words", [
    ("bent", ["tendon 'c2'", "straight between two sites"]),
    ("missing", ["actuator 'c9'"]),
    ("no joint", ["cylinder c2 has no moment arm"]),
    ("dead point", ["cylinder c1 has no moment arm", "dead point"]),
    ("singular", ["singular"]),
    ("stroke", ["leaves the stroke", "c1"]),
    ("not a motor", ["actuator 'c2'", "plain motor"]),
])
def test_bad_rig_is_exit_2_naming_the_part(tmp_path, case, words):
    sets = []
    edit = None
    if case == "no joint":  # both pivots of c2 on link 1: it moves nothing
        def edit(xml):
            xml = xml.replace('<site name="c2_eye" pos="0.15 0 0"/>', "")
            return xml.replace('<site name="c2_base" pos="0.3 0 -0.12"/>',
                               '<site name="c2_base" pos="0.3 0 -0.12"/>'
                               '<site name="c2_eye" pos="0.1 0 0.05"/>')
        sets += ["arm.joints=['j1']", "arm.cylinders=['c2']", "trajectory.points=[[0.0], [0.02]]"]
    elif case == "dead point":  # c1's base pivot in line with the joint and the rod eye
        def edit(xml):
            return xml.replace('<site name="c1_base" pos="-0.100 0 -0.12"/>',
                               '<site name="c1_base" pos="-0.3 0 0"/>')
        sets += ["arm.joints=['j1']", "arm.cylinders=['c1']", "trajectory.points=[[0.0], [0.02]]"]
    elif case == "singular":  # two cylinders on one tendon across both joints: equal rows
        def edit(xml):
            return xml.replace(
                "</tendon>", '<spatial name="span" limited="true" range="0.3 0.9">'
                '<site site="c1_base"/><site site="c2_eye"/></spatial></tendon>').replace(
                "</actuator>", '<motor name="x1" tendon="span" gear="1" ctrllimited="false"/>'
                '<motor name="x2" tendon="span" gear="1" ctrllimited="false"/></actuator>')
        sets += ["arm.cylinders=['x1', 'x2']"]
    rig = chain_rig(tmp_path, 2, edit=edit)
    xml_path = tmp_path / "chain.xml"
    if case == "bent":  # a third site on cylinder 2's path
        xml_path.write_text(xml_path.read_text().replace(
            '<site site="c2_base"/>', '<site site="c2_base"/><site site="c2_mid"/>').replace(
            "<worldbody>", '<worldbody><site name="c2_mid" pos="0 0 -0.3"/>'))
    elif case == "missing":
        sets.append("arm.cylinders=['c1', 'c9']")
    elif case == "stroke":
        sets.append("trajectory.points=[[0.0, 0.0], [-1.5, 0.0]]")
    elif case == "not a motor":
        xml_path.write_text(xml_path.read_text().replace('<motor name="c2" tendon="c2" gear="1"',
                                                         '<motor name="c2" tendon="c2" gear="2"'))
    rc, err = _run(tmp_path, f"rig='{rig}'", *sets)
    assert rc == 2, err
    for w in words:
        assert w in err, err


def test_gain_conditions_use_each_cylinder_own_friction():
    """check-gains evaluates every cylinder with its own friction sets (cylinders.NAME)."""
    from hydrocascade.config import cylinder_sections
    from hydrocascade.gains import evaluate

    cfg = load_config(overrides=["rig=excavator"])
    for c in evaluate(cfg):
        if c.name == "LuGre passivity":
            fric = cylinder_sections(cfg, c.cylinder)[2]
            s = fric.plus if c.direction == "+" else fric.minus
            assert c.value == s.sigma1
    sigma1 = {cylinder_sections(cfg, n)[2].plus.sigma1 for n in ("boom", "arm", "bucket")}
    assert len(sigma1) == 3  # the three cylinders differ, so the test can tell them apart


def test_orifice_without_regularisation_is_the_plain_root():
    """valve.dp_regularisation = 0: Q = k x sign(dp) sqrt(|dp|), and a run goes through."""
    from hydrocascade.hydraulics import regularised_root, regularised_root_slope

    for dp in (-4e6, -1.0, 2.5, 3e5):
        assert regularised_root(dp, 0.0) == pytest.approx(math.copysign(math.sqrt(abs(dp)), dp),
                                                          rel=1e-15)
        assert regularised_root_slope(dp, 0.0) == pytest.approx(0.5 / math.sqrt(abs(dp)),
                                                                rel=1e-12)
    assert regularised_root(0.0, 0.0) == 0.0 and math.isfinite(regularised_root_slope(0.0, 0.0))
    res = Simulation(load_config(overrides=["valve.dp_regularisation=0",
                                            "simulation.duration=0.5"])).run()
    assert res.status == "ok" and res.metrics["joints"]["shoulder"]["rms_error"] < 1e-3
