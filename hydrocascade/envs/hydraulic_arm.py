"""A Gymnasium environment for any rig: valve commands in, measurements out (docs/rl.md).

One environment step is one controller sample: the action (one valve command per
cylinder, volts) is held over ``1 / controller.rate`` seconds while the compiled loop
advances the arm, the valves, the chamber pressures and the friction at the physics
step, exactly as :meth:`hydrocascade.sim.Simulation.run` does with a controller in
Python; the observation is the measurement at the next sample, after the configured
sensor models, with the reference the arm is to follow.

The environment is a pure function of its configuration (the rig's values, a TOML file,
``dotted.key=value`` overrides) and of the seeds passed to ``reset``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from ..actuators import P_MIN, P_R, U_MAX
from ..config import Config, ConfigError, cylinder_sections, load_config
from ..hydraulics import regularised_root
from ..sim import Simulation, Stepper

#: the parts of the observation vector, in order: (name, per "joint" or "cylinder", unit)
OBSERVATION_PARTS = (
    ("q", "joint", "rad or m"),
    ("qdot", "joint", "rad/s or m/s"),
    ("q_d", "joint", "rad or m"),
    ("qdot_d", "joint", "rad/s or m/s"),
    ("y", "cylinder", "m"),
    ("ydot", "cylinder", "m/s"),
    ("p_a", "cylinder", "Pa"),
    ("p_b", "cylinder", "Pa"),
)

#: reward defaults (docs/rl.md, "Reward")
ERROR_SCALE = 0.01  # rad (m for a slide joint): an error of this size costs 1 per step
EFFORT_WEIGHT = 0.01  # per step, times the mean of (u / command_limit)^2
ERROR_CAP = 100.0  # the tracking term of one step is at most this


class HydraulicArmEnv(gym.Env):
    """A hydraulic arm tracking its rig's reference, driven valve command by valve command.

    ``rig``: a bundled rig's name or a rig TOML (default: the configuration's own
    ``rig``, else ``"paper"``); ``config``: a :class:`~hydrocascade.config.Config`, or the
    path of a configuration TOML; ``overrides``: ``dotted.key=value`` strings applied over
    both (as ``hydrocascade simulate --set``). ``error_scale``, ``effort_weight``,
    ``error_cap``: the reward's parameters (docs/rl.md).

    Observation (float64, SI), per joint then per cylinder: measured q, qdot; the
    reference q_d, qdot_d at the sample; y, ydot; measured p_a, p_b
    (:attr:`observation_names` lists them). Action: valve commands [V], one per cylinder,
    in [-command_limit, command_limit].
    """

    metadata = {"render_modes": []}

    def __init__(self, rig: str | None = None, overrides: Sequence[str] = (),
                 config: Config | str | Path | None = None, error_scale: float = ERROR_SCALE,
                 effort_weight: float = EFFORT_WEIGHT, error_cap: float = ERROR_CAP,
                 render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}: this environment does not render "
                             "(allowed: None)")
        for name, value, ok, allowed in (
                ("error_scale", error_scale, lambda v: v > 0, "> 0"),
                ("effort_weight", effort_weight, lambda v: v >= 0, ">= 0"),
                ("error_cap", error_cap, lambda v: v > 0, "> 0")):
            if not (isinstance(value, int | float) and np.isfinite(value) and ok(value)):
                raise ValueError(f"{name} = {value!r}: expected a finite number {allowed}")
        self.cfg = cfg = make_config(rig, overrides, config)
        self.error_scale, self.effort_weight = float(error_scale), float(effort_weight)
        self.error_cap = float(error_cap)
        self.render_mode = None
        self.sim = sim = Simulation(cfg)
        self.stepper = Stepper(sim)
        arm = sim.arm
        self.joint_names, self.cylinder_names = tuple(arm.joint_names), tuple(arm.cylinder_names)
        self.n_samples = self.stepper.n_samples
        self.period = 1.0 / cfg.controller.rate
        self.metadata = {"render_modes": [], "render_fps": cfg.controller.rate}
        self._u_max = sim.actuators.cyl[:, U_MAX].copy()
        self.action_space = spaces.Box(-self._u_max, self._u_max, dtype=np.float64)
        low, high = observation_bounds(sim, self.n_samples)
        self._low, self._high = low, high
        self.observation_space = spaces.Box(low, high, dtype=np.float64)
        self.observation_names = [f"{p}[{n}]" for p, kind, _ in OBSERVATION_PARTS
                                  for n in (self.joint_names if kind == "joint"
                                            else self.cylinder_names)]
        self.obs_slices = {}
        i = 0
        for p, kind, _ in OBSERVATION_PARTS:
            w = len(self.joint_names) if kind == "joint" else len(self.cylinder_names)
            self.obs_slices[p] = slice(i, i + w)
            i += w
        # the sensor seed of each episode is drawn from this generator (reset(seed=...))
        self._np_random, self._np_random_seed = gym.utils.seeding.np_random(cfg.sensors.seed)
        self._done = True

    # ------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options = {options!r}: this environment takes no reset options")
        sensor_seed = int(self.np_random.integers(0, 2**32))
        reason = self.stepper.reset(sensor_seed=sensor_seed)
        if reason is not None:  # pragma: no cover - the initial state is checked on load
            raise RuntimeError(f"the initial state is outside the envelope: {reason}")
        self._done = False
        obs, clipped = self._observe(None)
        return obs, self._info(clipped)

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset()")
        u = np.asarray(action, dtype=np.float64)
        n_c = len(self.cylinder_names)
        if u.shape != (n_c,):
            raise ValueError(f"action: expected {n_c} valve command(s) [V], one per cylinder "
                             f"({', '.join(self.cylinder_names)}), got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action = {u.tolist()}: every valve command must be finite "
                             f"(allowed: [-{self._u_max.max():g}, {self._u_max.max():g}] V)")
        u = np.clip(u, -self._u_max, self._u_max)
        st = self.stepper
        remaining = self.n_samples - st.sample  # this step and those after it
        reason = st.step(u)
        obs, clipped = self._observe(reason)
        terminated = reason is not None
        if terminated:
            reward = -(self.error_cap + self.effort_weight) * remaining
        else:
            e = (st.q - st.ref[0]) / self.error_scale
            effort = float(np.mean((u / self._u_max) ** 2))
            reward = -min(float(e @ e), self.error_cap) - self.effort_weight * effort
        truncated = not terminated and st.sample >= self.n_samples
        self._done = terminated or truncated
        info = self._info(clipped)
        if terminated:
            info["reason"] = reason
        return obs, float(reward), terminated, truncated, info

    def close(self):
        self._done = True

    # ------------------------------------------------------------- internals
    def _observe(self, reason: str | None) -> tuple[np.ndarray, bool]:
        """The observation vector at the stepper's sample, clipped to the box."""
        st, sl = self.stepper, self.obs_slices
        ref = st.ref
        obs = np.empty(self.observation_space.shape)
        if reason is None:
            m = st.meas
            obs[sl["q"]], obs[sl["qdot"]] = m.q, m.qdot
            obs[sl["p_a"]], obs[sl["p_b"]] = m.p_a, m.p_b
        else:  # the run left its envelope: the true state, as far as it is finite
            act = self.sim.actuators
            obs[sl["q"]], obs[sl["qdot"]] = st.q, st.qdot
            obs[sl["p_a"]], obs[sl["p_b"]] = act.p_a, act.p_b
        obs[sl["q_d"]], obs[sl["qdot_d"]] = ref[0], ref[1]
        obs[sl["y"]], obs[sl["ydot"]] = st.y, st.ydot
        if not np.all(np.isfinite(obs)):  # only a run that left its envelope
            obs = np.nan_to_num(obs, nan=0.0)
        clipped = bool(np.any(obs < self._low) or np.any(obs > self._high))
        if clipped:
            np.clip(obs, self._low, self._high, out=obs)
        return obs, clipped

    def _info(self, clipped: bool) -> dict:
        st = self.stepper
        return {"t": float(st.t), "sample": int(st.sample),
                "q_error": st.q - st.ref[0], "obs_clipped": clipped}


def make_config(rig: str | None, overrides: Sequence[str] = (),
                config: Config | str | Path | None = None) -> Config:
    """The configuration of an environment: ``config`` (a Config or a TOML path, default
    the rig's values), then ``rig`` (if given) and the ``overrides``."""
    if isinstance(overrides, str):
        raise ConfigError(f"overrides = {overrides!r}: expected a list of 'dotted.key=value' "
                          "strings, not one string")
    if rig is not None:
        for o in overrides:
            if str(o).split("=", 1)[0].strip() == "rig":
                raise ConfigError(f"overrides: {o!r} sets the rig of the {rig!r} environment; "
                                  "make that rig's environment instead (or "
                                  "HydraulicArmEnv(rig=...))")
    over = ([f"rig={rig!r}"] if rig is not None else []) + list(overrides)
    if config is None:
        return load_config(overrides=over)

    def mismatch(named):
        return ConfigError(f"config: its rig = {named!r} but the environment is for rig "
                           f"{rig!r}: make the {named!r} environment, or "
                           "HydraulicArmEnv(config=...) without a rig")
    if isinstance(config, Config):
        if rig is not None and config.rig != rig:
            raise mismatch(config.rig)
        if not overrides:
            return config
        from ..config import apply_overrides, config_from_dict, to_dict
        return config_from_dict(apply_overrides(to_dict(config), list(overrides)))
    if isinstance(config, str | Path):
        import tomllib

        from ..config import read_input_file
        try:
            named = tomllib.loads(read_input_file(config, "configuration file")).get("rig")
        except tomllib.TOMLDecodeError:
            named = None  # load_config reports it
        if rig is not None and named is not None and named != rig:
            raise mismatch(named)
        return load_config(config, overrides=over)
    raise ConfigError(f"config = {config!r}: expected a hydrocascade Config, the path of a "
                      "configuration TOML, or None")


def observation_bounds(sim: Simulation, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """The observation box: physical bounds of every part (docs/rl.md, "Observation").

    * y in [-o, stroke + o] (o = the envelope's end-stop overtravel, beyond which a run
      is stopped);
    * p_a, p_b in [cavitation floor, the envelope's pressure limit 2 p_s + 1 MPa],
      widened by the transducer offset and 6 noise standard deviations;
    * ydot within the piston speed at which a fully open valve edge passes the flow of
      the largest pressure drop the envelope allows, (p_limit - p_tank);
    * q within the poses that keep every cylinder within [-o, stroke + o] (each joint
      swept from the initial pose with the others held there), widened to the
      reference's range; qdot within the joint speeds those piston speeds allow over
      these poses (qdot = pinv(J-bar) ydot); q_d, qdot_d the same ranges.
    """
    arm, act, env, cfg = sim.arm, sim.actuators, sim.envelope, sim.cfg
    n_j, n_c = arm.n_joints, arm.n_cylinders
    o = env.y_overtravel
    y_lo, y_hi = np.full(n_c, -o), arm.stroke + o
    sens = cfg.sensors
    margin = abs(sens.pressure_offset) + 6.0 * sens.pressure_noise
    p_lo = act.cyl[:, P_MIN] - margin
    p_hi = np.full(n_c, env.p_max) + margin
    if sens.pressure_range > 0:
        p_lo = np.minimum(p_lo, 0.0)
        p_hi = np.maximum(p_hi, sens.pressure_range)
    v_max = np.zeros(n_c)
    for i, name in enumerate(arm.cylinder_names):
        _, v, _ = cylinder_sections(cfg, name)
        root = regularised_root(env.p_max - act.cyl[i, P_R], v.dp_regularisation)
        v_max[i] = max(v.k_a * root / act.A_a[i], v.k_b * root / act.A_b[i])
    q_lo, q_hi, qd_max = _joint_ranges(sim, v_max)
    # the reference at every sample of the run
    ts = np.arange(n_samples + 1) / cfg.controller.rate
    ref = np.zeros((4, n_j))
    qd_ref = np.array([sim.trajectory.evaluate(t, ref)[:2].copy() for t in ts])
    q_lo = np.minimum(q_lo, qd_ref[:, 0].min(axis=0))
    q_hi = np.maximum(q_hi, qd_ref[:, 0].max(axis=0))
    qd_max = np.maximum(qd_max, np.abs(qd_ref[:, 1]).max(axis=0))
    if sens.encoder_counts:  # a reading is within one count of the angle
        res = 2.0 * np.pi / sens.encoder_counts
        q_lo, q_hi = q_lo - res, q_hi + res
        qd_max = qd_max + res * cfg.controller.rate
    low = np.concatenate([q_lo, -qd_max, q_lo, -qd_max, y_lo, -v_max, p_lo, p_lo])
    high = np.concatenate([q_hi, qd_max, q_hi, qd_max, y_hi, v_max, p_hi, p_hi])
    return low, high


def _joint_ranges(sim: Simulation, v_max: np.ndarray, n: int = 720
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per joint: the interval of poses (the others at the initial pose) that keeps every
    cylinder within its stroke and the envelope's overtravel, one sweep step beyond, and
    the largest |qdot| that piston speeds within ``v_max`` give over it."""
    arm, m = sim.arm, sim.m
    o = sim.envelope.y_overtravel
    d = mujoco.MjData(m)
    q0 = sim.d.qpos.copy()
    n_j = arm.n_joints
    lo, hi, qd = np.zeros(n_j), np.zeros(n_j), np.zeros(n_j)
    J = np.zeros((arm.n_cylinders, n_j))
    for j in range(n_j):
        a = arm.qpos_adr[j]
        span = np.pi if arm.joint_kinds[j] == "hinge" else 2.0 * float(arm.stroke.sum()) + 2 * o
        grid = q0[a] + np.linspace(-span, span, 2 * n + 1)
        ok = np.zeros(grid.size, dtype=bool)
        speed = np.zeros(grid.size)
        for g, qj in enumerate(grid):
            d.qpos[:] = q0
            d.qpos[a] = qj
            mujoco.mj_fwdPosition(m, d)
            y = arm.y(d)
            ok[g] = bool(np.all((y >= -o) & (y <= arm.stroke + o)))
            arm.jbar(d, J)
            speed[g] = np.abs(np.linalg.pinv(J)[j]) @ v_max
        left = right = n
        while left > 0 and ok[left - 1]:
            left -= 1
        while right < grid.size - 1 and ok[right + 1]:
            right += 1
        left, right = max(left - 1, 0), min(right + 1, grid.size - 1)
        lo[j], hi[j] = grid[left], grid[right]
        qd[j] = speed[left + 1:right].max()
    return lo, hi, qd
