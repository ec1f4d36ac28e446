"""The paper's cascade controller as a policy for the environment (docs/rl.md)."""

from __future__ import annotations

import numpy as np

from ..controller import CascadeController, Measurement


class CascadeExpert:
    """The cascade controller with its friction observer, computing the valve commands
    from the environment's observation: ``action = expert(obs, info)``.

    It reads the measured q, qdot, p_a, p_b from the observation and the sample time
    from ``info["t"]``, and keeps the controller's own state (the observer's z hat, the
    last f_Hd) between calls; an observation at t = 0 starts a new episode. It is the
    controller :meth:`hydrocascade.sim.Simulation.run` runs, built from the environment's
    configuration (its gains, ``controller.model_error`` and
    ``controller.friction_compensation``), so an episode driven by it is the simulated
    run of that configuration, sample for sample.
    """

    def __init__(self, env):
        u = env.unwrapped
        self.cfg = u.cfg
        self.controller = CascadeController(u.cfg, u.sim.trajectory)
        self._sl = u.obs_slices
        self._started = False

    def reset(self) -> None:
        """Forget the last episode (the next call starts the controller afresh)."""
        self._started = False

    def __call__(self, obs: np.ndarray, info: dict) -> np.ndarray:
        sl = self._sl
        meas = Measurement(obs[sl["q"]], obs[sl["qdot"]], obs[sl["p_a"]], obs[sl["p_b"]])
        t = float(info["t"])
        if not self._started or t <= 0.0:
            self.controller.reset(t, meas)
            self._started = True
        return np.array(self.controller.update(t, meas), dtype=np.float64)
