"""The Gymnasium environments (hydrocascade.envs, docs/rl.md): the API checker on every
bundled rig, rollouts, the expert policy against random actions and against the simulated
run, seeding, the envelope, and bad input. Skipped without gymnasium (the ``rl`` extra)."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import hydrocascade.envs as he  # noqa: E402
from hydrocascade.config import load_config  # noqa: E402
from hydrocascade.rigs import bundled_rigs  # noqa: E402
from hydrocascade.sim import Simulation  # noqa: E402

DOC = Path(__file__).resolve().parents[1] / "docs" / "rl.md"
RIGS = [r.name for r in bundled_rigs()]
#: gymnasium's advice for any action box other than [-1, 1]; the actions here are volts
ACTION_ADVICE = "recommend using a symmetric and normalized space"


def test_every_bundled_rig_is_registered():
    assert sorted(he.ENV_IDS) == sorted(f"HydroCascade/{r}-v0" for r in RIGS)
    assert {"paper", "paper-2dof", "excavator", "single-cylinder"} <= set(RIGS)
    for i in he.ENV_IDS:
        assert i in gym.registry
    env = gym.make("hydrocascade.envs:HydroCascade/single-cylinder-v0")
    assert env.unwrapped.cfg.rig == "single-cylinder"


@pytest.mark.parametrize("rig", RIGS)
def test_check_env_passes(rig):
    env = gym.make(he.env_id(rig))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    other = [str(w.message) for w in caught if ACTION_ADVICE not in str(w.message)]
    assert other == []
    u = env.unwrapped
    n_j, n_c = len(u.joint_names), len(u.cylinder_names)
    assert u.observation_space.shape == (4 * n_j + 4 * n_c,)
    assert u.action_space.shape == (n_c,)
    assert np.all(np.isfinite(u.observation_space.low))
    assert np.all(np.isfinite(u.observation_space.high))


@pytest.mark.parametrize("rig", RIGS)
def test_random_rollout_of_1000_steps(rig):
    env = gym.make(he.env_id(rig))
    env.action_space.seed(3)
    obs, info = env.reset(seed=3)
    steps = episodes = 0
    while steps < 1000:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert obs in env.observation_space
        assert np.isfinite(reward) and reward <= 0.0
        assert info["sample"] == round(info["t"] * env.unwrapped.cfg.controller.rate)
        if terminated or truncated:
            episodes += 1
            obs, info = env.reset()
    assert steps == 1000
    assert info["t"] > 0.0


def _episode(env, policy, seed=0):
    obs, info = env.reset(seed=seed)
    ret, qs, n = 0.0, [env.unwrapped.stepper.q.copy()], 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        ret += reward
        n += 1
        qs.append(env.unwrapped.stepper.q.copy())
        if terminated or truncated:
            return ret, np.array(qs), n, terminated, info


@pytest.mark.parametrize("rig", ["paper", "excavator"])
def test_cascade_expert_far_better_than_random(rig):
    env = gym.make(he.env_id(rig), overrides=["simulation.duration=2"])
    expert = he.CascadeExpert(env)
    r_exp, _, n_exp, term_exp, _ = _episode(env, expert)
    env.action_space.seed(0)
    r_rand, _, _, _, _ = _episode(env, lambda obs, info: env.action_space.sample())
    assert not term_exp and n_exp == 2000
    assert r_rand < 0.0 and r_exp < 0.0
    assert r_exp > 1e-3 * r_rand  # three orders of magnitude closer to zero


def test_expert_episode_is_the_simulated_run():
    """The expert through the environment is Simulation.run of the same configuration,
    sample for sample: the environment adds nothing to the physics."""
    over = ["simulation.duration=1"]
    env = gym.make("HydroCascade/paper-v0", overrides=over)
    _, qs, n, _, _ = _episode(env, he.CascadeExpert(env))
    res = Simulation(load_config(overrides=over)).run(keep_history=True)
    q_run = res.history["/arm/state"]["q"]  # logged at the controller rate here
    assert n == 1000 and q_run.shape[0] == 1000
    np.testing.assert_array_equal(qs[:-1], q_run)


def test_reset_seed_reproduces_the_sensor_noise():
    env = gym.make("HydroCascade/paper-v0", overrides=["sensors.pressure_noise=2e4",
                                                       "sensors.encoder_counts=20000"])
    u = np.full(1, 1.5)

    def trace(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(20):
            out.append(env.step(u)[0])
        return np.array(out)

    a, b, c = trace(5), trace(5), trace(6)
    np.testing.assert_array_equal(a, b)
    p = env.unwrapped.obs_slices["p_a"]
    assert not np.array_equal(a[:, p], c[:, p])
    # the noise is in the readings only: with the commands given, the arm moves the same
    y = env.unwrapped.obs_slices["y"]
    np.testing.assert_array_equal(a[:, y], c[:, y])
    # a fresh environment of the same configuration: the same episodes
    env2 = gym.make("HydroCascade/paper-v0", overrides=["sensors.pressure_noise=2e4",
                                                        "sensors.encoder_counts=20000"])
    obs, _ = env2.reset(seed=5)
    np.testing.assert_array_equal(obs, a[0])


def test_truncated_at_the_duration():
    env = gym.make("HydroCascade/single-cylinder-v0", overrides=["simulation.duration=0.01"])
    env.reset(seed=0)
    for k in range(1, 11):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1))
        assert not terminated
        assert truncated is (k == 10)
    assert info["t"] == pytest.approx(0.01)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))


def test_terminated_when_driven_into_an_end_stop():
    env = gym.make("HydroCascade/paper-v0")
    u = env.unwrapped
    env.reset(seed=0)
    for k in range(u.n_samples):  # noqa: B007 - k is the step that terminated
        obs, reward, terminated, truncated, info = env.step(env.action_space.high)
        if terminated:
            break
    assert terminated and not truncated
    assert "end stop" in info["reason"] and "max_end_stop_speed" in info["reason"]
    assert obs in env.observation_space
    # terminating costs the worst reward of every step left, this one included
    assert reward == pytest.approx(-(u.error_cap + u.effort_weight) * (u.n_samples - k))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))
    env.reset()  # and it starts again
    assert env.step(np.zeros(1))[2] is False


def test_reward_is_the_documented_formula():
    env = gym.make("HydroCascade/paper-2dof-v0", error_scale=0.002, effort_weight=0.5,
                   error_cap=1e9)
    u = env.unwrapped
    env.reset(seed=0)
    a = np.array([3.0, -12.0])  # the second command is clipped to -10 V
    obs, reward, *_ , info = env.step(a)
    e = (u.stepper.q - u.stepper.ref[0]) / 0.002
    expected = -float(e @ e) - 0.5 * np.mean((np.array([3.0, -10.0]) / 10.0) ** 2)
    assert reward == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(info["q_error"], u.stepper.q - u.stepper.ref[0])
    env = gym.make("HydroCascade/paper-2dof-v0", error_cap=1e-12, effort_weight=0.0)
    env.reset(seed=0)
    assert env.step(np.zeros(2))[1] == pytest.approx(-1e-12)


def test_observation_is_the_measurement_and_the_reference():
    env = gym.make("HydroCascade/paper-2dof-v0")
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    obs, *_ = env.step(np.array([2.0, -2.0]))
    st, sl = u.stepper, u.obs_slices
    np.testing.assert_array_equal(obs[sl["q"]], st.meas.q)
    np.testing.assert_array_equal(obs[sl["p_b"]], st.meas.p_b)
    np.testing.assert_array_equal(obs[sl["q_d"]], u.sim.trajectory.evaluate(0.001)[0])
    np.testing.assert_array_equal(obs[sl["y"]], u.sim.arm.y(u.sim.d))
    assert u.observation_names[:2] == ["q[shoulder]", "q[elbow]"]
    assert u.observation_names[-1] == "p_b[cylinder2]"


def test_observation_bounds_are_the_physical_ones():
    env = gym.make("HydroCascade/paper-v0")
    u = env.unwrapped
    lo, hi, sl = u.observation_space.low, u.observation_space.high, u.obs_slices
    cfg = u.cfg
    assert hi[sl["p_a"]][0] == 2.0 * cfg.valve.supply_pressure + 1e6
    assert lo[sl["p_b"]][0] == cfg.cylinder.cavitation_pressure
    assert lo[sl["y"]][0] == -0.005 and hi[sl["y"]][0] == pytest.approx(cfg.cylinder.stroke + 0.005)
    # the joint's bounds: just past the poses that put the cylinder at its overtravel
    import mujoco
    d = mujoco.MjData(u.sim.m)
    d.qpos[:] = u.sim.d.qpos
    for q, inside in ((lo[sl["q"]][0], False), (hi[sl["q"]][0], False),
                      (lo[sl["q"]][0] + 0.02, True), (hi[sl["q"]][0] - 0.02, True)):
        d.qpos[u.sim.arm.qpos_adr[0]] = q
        mujoco.mj_fwdPosition(u.sim.m, d)
        y = u.sim.arm.y(d)[0]
        assert bool(-0.005 <= y <= cfg.cylinder.stroke + 0.005) is inside, (q, y)
    ref = [u.sim.trajectory.evaluate(t)[0, 0] for t in np.arange(0, 24, 0.01)]
    assert lo[sl["q_d"]][0] <= min(ref) and max(ref) <= hi[sl["q_d"]][0]


def test_config_argument_and_overrides_agree(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('rig = "single-cylinder"\n[simulation]\nduration = 0.5\n')
    a = he.HydraulicArmEnv(config=path)
    b = gym.make("HydroCascade/single-cylinder-v0", overrides=["simulation.duration=0.5"])
    c = he.HydraulicArmEnv(config=load_config(overrides=["rig=single-cylinder"]),
                           overrides=["simulation.duration=0.5"])
    assert a.n_samples == b.unwrapped.n_samples == c.n_samples == 500
    oa, ob, oc = (e.reset(seed=1)[0] for e in (a, b, c))
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_array_equal(oa, oc)
    with pytest.raises(ValueError, match="its rig = 'single-cylinder' but the environment is "
                                         "for rig 'paper'"):
        gym.make("HydroCascade/paper-v0", config=path)
    missing = tmp_path / "nothing.toml"
    with pytest.raises(ValueError, match="nothing.toml: configuration file not found"):
        gym.make("HydroCascade/paper-v0", config=missing)


@pytest.mark.filterwarnings("ignore:.*render_mode:UserWarning")
@pytest.mark.parametrize("kwargs, match", [
    ({"overrides": ["valve.nonsense=1"]}, "valve.nonsense"),
    ({"overrides": "simulation.duration=1"}, "overrides"),
    ({"error_scale": 0.0}, r"error_scale = 0\.0: expected a finite number > 0"),
    ({"effort_weight": -1}, "effort_weight"),
    ({"error_cap": float("nan")}, "error_cap"),
    ({"render_mode": "human"}, "render_mode"),
    ({"config": load_config(overrides=["rig=excavator"])}, "its rig = 'excavator'"),
    ({"overrides": ["rig=excavator"]}, "sets the rig of the 'paper' environment"),
    ({"config": 3}, "config = 3"),
])
def test_bad_configuration(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("HydroCascade/paper-v0", **kwargs)


def test_bad_action():
    env = gym.make("HydroCascade/excavator-v0", overrides=["simulation.duration=1"])
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action: expected 3 valve command.*boom, arm, "
                                         r"bucket.*shape \(2,\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="must be finite"):
        env.step(np.array([0.0, np.nan, 0.0]))


# ------------------------------------------------------------------------ docs/rl.md
def _recipe(name: str) -> str:
    m = re.search(rf"<!-- tested: {re.escape(name)} -->\s*```python\n(.*?)```", DOC.read_text(),
                  re.S)
    assert m, f"no tested recipe {name!r} in {DOC}"
    return m.group(1)


@pytest.mark.parametrize("name", ["random", "expert"])
def test_doc_recipes_run(name):
    ns: dict = {"__name__": f"recipe_{name}"}
    exec(compile(_recipe(name), f"docs/rl.md:{name}", "exec"), ns)  # noqa: S102
    assert np.isfinite(ns["total"]) and ns["total"] < 0.0


def test_doc_observation_table_lists_every_part():
    text = DOC.read_text()
    rows = re.findall(r"^\| `(\w+)` \| per (joint|cylinder) \| ([^|]+) \|", text, re.M)
    assert [(n, k, unit.strip()) for n, k, unit in rows] == list(he.OBSERVATION_PARTS)
    for value in (he.ERROR_SCALE, he.EFFORT_WEIGHT, he.ERROR_CAP):
        assert f"{value:g}" in text
