"""What the controller measures: ideal by default, realistic models as options (seeded).

* joint angles: exact, or an incremental encoder of ``encoder_counts`` per revolution
  (the angle floored to whole counts from the start pose, as a counter does);
* joint velocities: exact, or the filtered difference of the measured angles
  (first-order low pass at ``velocity_filter`` Hz; raw difference when the cut-off is 0
  and the encoder is on), as on the rig;
* chamber pressures: exact, or transducers with offset, Gaussian noise and a
  full-scale range (readings clipped to [0, range]);
* a computation delay of ``delay_samples`` samples between measurement and use;
* piston positions and velocities y, ydot: exact (no cylinder sensor model).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .config import SensorConfig
from .controllers.api import Measurement


class Sensors:
    """Turns the true plant state at a sample instant into the controller's measurement."""

    def __init__(self, cfg: SensorConfig, period: float, n_joints: int, n_cylinders: int):
        self.cfg = cfg
        self.T = period
        self.rng = np.random.default_rng(cfg.seed)
        self.ideal = (cfg.encoder_counts == 0 and cfg.velocity_filter == 0.0 and
                      cfg.pressure_noise == 0.0 and cfg.pressure_offset == 0.0 and
                      cfg.pressure_range == 0.0 and cfg.delay_samples == 0)
        self._res = 2.0 * math.pi / cfg.encoder_counts if cfg.encoder_counts else 0.0
        self._q0 = None
        self._q_prev = np.zeros(n_joints)
        self._v = np.zeros(n_joints)
        fc = cfg.velocity_filter
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * fc * period) if fc > 0 else 1.0
        self._queue: deque[Measurement] = deque()
        self._out = Measurement(np.zeros(n_joints), np.zeros(n_joints), np.zeros(n_cylinders),
                                np.zeros(n_cylinders), np.zeros(n_cylinders),
                                np.zeros(n_cylinders))

    def _angle(self, q: np.ndarray) -> np.ndarray:
        if not self._res:
            return q.copy()
        # counts since power-up (the start pose reads as its exact angle)
        return self._q0 + np.floor((q - self._q0) / self._res + 1e-9) * self._res

    def measure(self, q, qdot, p_a, p_b, y=None, ydot=None) -> Measurement:
        """The measurement the controller uses at this sample (after the configured delay).

        ``y``, ``ydot`` (the pistons' true positions and velocities) pass through exactly;
        without them the measurement's y and ydot are zeros."""
        o = self._out
        if y is not None:
            o.y[:] = y
        if ydot is not None:
            o.ydot[:] = ydot
        if self.ideal:
            o.q[:] = q
            o.qdot[:] = qdot
            o.p_a[:] = p_a
            o.p_b[:] = p_b
            return o
        c = self.cfg
        if self._q0 is None:
            self._q0 = q.copy()
            self._q_prev = q.copy()
            self._v = qdot.copy()
        qm = self._angle(q)
        if c.encoder_counts or c.velocity_filter > 0:
            raw = (qm - self._q_prev) / self.T
            self._v = self._v + self._alpha * (raw - self._v)
            vm = self._v.copy()
        else:
            vm = qdot.copy()
        self._q_prev = qm
        pa = p_a + c.pressure_offset
        pb = p_b + c.pressure_offset
        if c.pressure_noise > 0:
            pa = pa + self.rng.normal(0.0, c.pressure_noise, pa.shape)
            pb = pb + self.rng.normal(0.0, c.pressure_noise, pb.shape)
        if c.pressure_range > 0:
            pa = np.clip(pa, 0.0, c.pressure_range)
            pb = np.clip(pb, 0.0, c.pressure_range)
        m = Measurement(qm, vm, np.asarray(pa, dtype=float), np.asarray(pb, dtype=float),
                        o.y.copy(), o.ydot.copy())
        self._queue.append(m)
        if len(self._queue) > c.delay_samples:
            return self._queue.popleft()
        return self._queue[0]
