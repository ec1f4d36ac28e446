"""The plant in the loop: static equilibrium, a closed valve holds, energy is conserved."""

import math

import mujoco
import numpy as np
import pytest

from hydrocascade.config import load_config
from hydrocascade.sim import Simulation

CLOSED = ["controller.kind='open_loop'", "controller.open_loop.profile='constant'",
          "controller.open_loop.offset=0.0"]


def test_initial_state_is_rig_md_equilibrium():
    sim = Simulation(load_config())
    act = sim.actuators
    # docs/rig.md: p_a = p_b = (gravity torque / J-bar) / (A_a - A_b), about 24.65 bar
    assert act.p_a[0] == act.p_b[0]
    assert act.p_a[0] == pytest.approx(24.65e5, rel=1e-3)
    assert act.z[0] == 0.0 and act.u_s[0] == 0.0
    assert act.A_a[0] == pytest.approx(4.909e-4, rel=1e-3)
    assert act.A_b[0] == pytest.approx(2.364e-4, rel=1e-3)


@pytest.mark.parametrize("friction", [True, False])
def test_closed_valve_holds_the_arm(friction):
    cfg = load_config(overrides=CLOSED + ["simulation.duration=2.0",
                                          f"friction.enabled={str(friction).lower()}"])
    res = Simulation(cfg).run(keep_history=True)
    assert res.status == "ok"
    arm, cyl = res.history["/arm/state"], res.history["/cylinder/state"]
    drift = np.max(np.abs(arm["q"][:, 0] - arm["q"][0, 0]))
    assert drift < 1e-5, drift
    # equal chamber pressures: no leakage flow, so the pressures stay put
    assert np.max(np.abs(cyl["p_a"] - cyl["p_a"][0])) < 1.0  # Pa, of 24.65e5
    assert np.all(cyl["opening"] == 0.0)


def test_leakage_moves_oil_across_the_piston_and_never_out():
    """Unequal chambers, valve closed: leakage C_li equalises the pressures quickly; the
    oil in the two chambers together, sum of V exp(p / beta) (mass at constant beta), is
    conserved while the piston creeps under its load.
    """
    cfg = load_config(overrides=CLOSED + ["simulation.duration=1.0", "friction.enabled=false",
                                          "cylinder.leakage=1e-11"])
    sim = Simulation(cfg)
    act = sim.actuators
    act.p_a[:] += 2e5
    act.p_b[:] += 2e5 * act.A_a / act.A_b  # same f_H: the arm starts at rest
    res = sim.run(keep_history=True)
    c = res.history["/cylinder/state"]
    dp = c["p_a"][:, 0] - c["p_b"][:, 0]
    assert abs(dp[20]) < 0.5 * abs(dp[0])  # tau = 1/(beta C_li (1/V_a + 1/V_b)) ~ 3 ms
    y = c["y"][:, 0]
    beta = cfg.cylinder.bulk_modulus
    Va = 3e-5 + act.A_a[0] * y
    Vb = 3e-5 + act.A_b[0] * (0.2 - y)
    mass = Va * np.exp(c["p_a"][:, 0] / beta) + Vb * np.exp(c["p_b"][:, 0] / beta)
    # (leakage conserves V p, compression V exp(p / beta): equal to O(p / beta) of the leak)
    np.testing.assert_allclose(mass, mass[0], rtol=1e-7)
    assert abs(y[-1] - y[0]) > 1e-6  # the loaded piston creeps through its own leakage


def _energy(model, q, qdot):
    m = model
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    d = mujoco.MjData(m)
    d.qpos[:] = q
    d.qvel[:] = qdot
    mujoco.mj_forward(m, d)
    return d.energy[0] + d.energy[1]


def test_energy_is_conserved_with_valve_closed_and_no_friction_or_leakage():
    """Arm + oil springs: KE + PE_g - sum of the integral of p dV over both chambers is constant.

    With the valve closed and no leakage, dp/dt = -beta dV/dt / V, so p = p0 - beta ln(V/V0)
    and the oil energy -int p dV is a function of the chamber volume alone. Semi-implicit
    Euler then keeps the energy error bounded (O(dt), no drift). Integrating the
    compression with the start-of-step velocity instead drifts (energy grows ~4.6 %/s).
    """
    cfg = load_config(overrides=CLOSED + ["simulation.duration=2.0", "friction.enabled=false",
                                          "cylinder.leakage=0.0", "simulation.timestep=1e-4"])
    sim = Simulation(cfg)
    sim.d.qvel[0] = 0.02  # rad/s kick: a 17 Hz oil-spring oscillation
    res = sim.run(keep_history=True)
    a, c = res.history["/arm/state"], res.history["/cylinder/state"]
    A_a, A_b = sim.actuators.A_a[0], sim.actuators.A_b[0]
    beta, stroke = cfg.cylinder.bulk_modulus, cfg.cylinder.stroke
    y = c["y"][:, 0]
    Va = cfg.cylinder.dead_volume_a + A_a * y
    Vb = cfg.cylinder.dead_volume_b + A_b * (stroke - y)

    def oil(V, V0, p0):  # -int_{V0}^{V} (p0 - beta ln(v/V0)) dv
        return -(p0 * (V - V0) - beta * (V * np.log(V / V0) - (V - V0)))
    pa0, pb0 = c["p_a"][0, 0], c["p_b"][0, 0]
    e_oil = oil(Va, Va[0], pa0) + oil(Vb, Vb[0], pb0)
    e_arm = np.array([_energy(sim.arm.model, q, v) for q, v in zip(a["q"], a["qdot"], strict=True)])
    total = e_arm + e_oil
    ke0 = 0.5 * 7.3204 * 0.02**2
    assert np.max(e_arm) - np.min(e_arm) > 0.5 * ke0  # energy really moves between arm and oil
    dev = np.abs(total - total[0])
    assert np.max(dev) < 0.01 * ke0
    first, last = np.max(dev[:500]), np.max(dev[-500:])
    assert last < 1.05 * first  # bounded, not drifting
    # the pressures follow p = p0 - beta ln(V/V0) exactly (no flow)
    np.testing.assert_allclose(c["p_a"][:, 0], pa0 - beta * np.log(Va / Va[0]), rtol=0, atol=1e-3)
    np.testing.assert_allclose(c["p_b"][:, 0], pb0 - beta * np.log(Vb / Vb[0]), rtol=0, atol=1e-3)
    # the oscillation frequency is the oil spring's: k = beta (A_a^2/V_a + A_b^2/V_b)
    k = beta * (A_a**2 / Va[0] + A_b**2 / Vb[0])
    J = sim._truth.jbar()[0, 0]
    f_expected = math.sqrt(k * J**2 / 7.3204) / (2 * math.pi)
    q = a["q"][:, 0] - np.mean(a["q"][:, 0])
    crossings = np.sum((q[:-1] < 0) & (q[1:] >= 0))
    assert crossings == pytest.approx(2.0 * f_expected, abs=1.5)


def test_same_configuration_twice_is_bit_identical():
    cfg = load_config(overrides=["simulation.duration=1.0"])
    a = Simulation(cfg).run(keep_history=True).history
    b = Simulation(cfg).run(keep_history=True).history
    for topic in ("/arm/state", "/cylinder/state", "/controller/state"):
        for f in a[topic]:
            assert np.array_equal(a[topic][f], b[topic][f]), (topic, f)


@pytest.mark.parametrize("v", [0.004, -0.004, 0.0])
@pytest.mark.parametrize("pressure", [False, True])
def test_plant_step_reports_eq6_of_its_direction_and_f_l(v, pressure):
    """plant_step called directly (the first-order coupling): f_f is Eq. 6 (friction_force)
    with the step-mean dz/dt and the parameter set of v's direction (pressure-scaled when
    on), and f_L = f_H - f_f."""
    from hydrocascade import friction as fr
    from hydrocascade import hydraulics as hy
    from hydrocascade.actuators import (
        A_A,
        A_B,
        OUT_FF,
        OUT_FH,
        OUT_FL,
        Actuators,
        direction_params,
        plant_step,
    )

    cfg = load_config(overrides=[f"friction.pressure.enabled={str(pressure).lower()}",
                                 "simulation.hydraulic_substeps=2",
                                 "simulation.coupling='first_order'"])
    act = Actuators(cfg, 1)
    y = np.array([0.1])
    act.set_state(np.array([26e5]), np.array([23e5]), 1.4, 3e-5, y)
    dt = 1e-4
    for _ in range(3):
        z_old, p_a, p_b = act.z.copy(), act.p_a.copy(), act.p_b.copy()
        pars = direction_params(act.fric, act.pdep, 0, v, p_a[0], p_b[0])
        plant_step(y, np.array([v]), np.array([2.5]), dt, act.record)
        s0, s1, s2, fc, fs = pars[:5]
        d = fr.select_direction(v)
        if pressure:
            pm = 0.5 * (p_a[0] + p_b[0])
            scale = [fr.pressure_scale(pm, cfg.friction.pressure.p_ref, k) for k in
                     (cfg.friction.pressure.k_sigma0, cfg.friction.pressure.k_sigma1,
                      cfg.friction.pressure.k_F_c)]
            assert (s0, s1, fc, fs) == fr.pressure_scaled(*act.fric[d, 0, :2],
                                                          *act.fric[d, 0, 3:5], *scale)
            assert s0 != act.fric[d, 0, 0]
        else:
            assert pars == tuple(act.fric[d, 0])
        out = act.out[0]
        assert out[OUT_FF] == fr.friction_force(act.z[0], act.z[0] - z_old[0], dt, v, s0, s1,
                                                s2)
        assert out[OUT_FH] == hy.hydraulic_force(act.p_a[0], act.p_b[0], act.cyl[0, A_A],
                                                 act.cyl[0, A_B])
        assert out[OUT_FL] == out[OUT_FH] - out[OUT_FF]
    assert (act.z[0] != 3e-5) == (v != 0.0)  # the bristles move, or hold at rest
