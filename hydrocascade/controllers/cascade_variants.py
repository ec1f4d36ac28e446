"""Three baselines built on the paper's cascade: the same mechanical law (Eq. 14), force law
(Eq. 18), dead-zone inverse and gains (``controller.gains``), another friction estimate.

* ``cascade_static`` (:class:`StaticFrictionCascade`): a static Stribeck feed-forward
  instead of the observer, f_f hat = g_ss(ydot) m(ydot) + sigma2 ydot with the model's
  Stribeck curve g_ss(v) = F_c + (F_s - F_c) exp(-(v / v_s)^2) and m(v) = 2/pi atan(k_v v)
  (Eq. A1): the classical model-based friction compensation (Armstrong-Helouvry, Dupont and
  Canudas de Wit, Automatica 30(7), 1994), no internal state.
* ``cascade_lischinsky`` (:class:`LischinskyCascade`): the observer without its correction
  term, K_obs = 0 (Eq. 12), which is the observer of Canudas de Wit, Olsson, Astrom and
  Lischinsky (IEEE TAC 40(3), 1995) driven by the model's velocity alone; the paper's term
  -K_obs J-bar s0 is what its stability proof adds.
* ``cascade_adaptive`` (:class:`AdaptiveFrictionCascade`): the observer's dynamic
  friction sigma0 z hat + sigma1 dz hat/dt scaled by a level theta adapted online,
  dtheta/dt = -gamma (J-bar s0) (sigma0 z hat + sigma1 dz hat/dt), projected onto
  [theta_min, theta_max], after Canudas de Wit and Lischinsky, Adaptive friction
  compensation with partially known dynamic friction model, Int. J. Adaptive Control and
  Signal Processing 11(1), 65-80, 1997. theta corrects a friction level the model has
  wrong (a wrong F_c, F_s); gamma is found by ``studies/adaptive_gain.toml``.

docs/controllers.md lists their equations, parameters and the comparison.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..config import ConfigError, GainsConfig, _p
from ..controller import FC_ADAPTIVE, FC_STATIC, CascadeController
from ..logfields import CASCADE_TELEMETRY, TelemetryField

__all__ = ["StaticFrictionCascade", "LischinskyCascade", "AdaptiveFrictionCascade",
           "AdaptiveParams"]


class StaticFrictionCascade(CascadeController):
    """The cascade with a static Stribeck friction feed-forward instead of the observer."""

    telemetry_fields = (
        TelemetryField("f_hydraulic_desired", "N", "cylinder",
                       "desired hydraulic force f_Hd (Eq. 14)"),
        TelemetryField("f_friction_estimate", "N", "cylinder",
                       "static friction feed-forward g_ss(ydot) m(ydot) + sigma2 ydot"),
    )
    fc_mode = FC_STATIC

    def __init__(self, ctx):
        super().__init__(ctx)
        # no observer state, so the Lyapunov function of Eq. A11 is not logged
        self.compiled = self.compiled._replace(probe=None)


class LischinskyCascade(CascadeController):
    """The cascade whose observer has no correction term (K_obs = 0)."""

    def gains_of(self, cfg) -> GainsConfig:
        return dataclasses.replace(cfg.controller.gains, K_obs=0.0)


@dataclass
class AdaptiveParams:
    """The adaptation of the friction level theta (``controller.params``)."""

    gamma: float = _p(316.227766017, "1/J", "adaptation gain of theta: dtheta/dt = -gamma "
                      "(J-bar s0) (sigma0 z hat + sigma1 dz hat/dt); studies/adaptive_gain.toml",
                      ge=0.0)
    theta_min: float = _p(0.2, "-", "lower bound of theta (projection)", ge=0.0)
    theta_max: float = _p(3.0, "-", "upper bound of theta (projection)", gt=0.0)
    theta0: float = _p(1.0, "-", "theta at the start (1: the model's friction)", ge=0.0)


class AdaptiveFrictionCascade(CascadeController):
    """The cascade with the observer's friction scaled by an adapted level theta."""

    Params = AdaptiveParams
    telemetry_fields = (*CASCADE_TELEMETRY,
                        TelemetryField("friction_level", "1", "cylinder",
                                       "adapted friction level theta (1: the model's)"))
    fc_mode = FC_ADAPTIVE

    def __init__(self, ctx):
        p = ctx.params
        if not p.theta_min <= p.theta0 <= p.theta_max:
            raise ConfigError(f"controller.params: theta_min <= theta0 <= theta_max must hold, "
                              f"got {p.theta_min}, {p.theta0}, {p.theta_max}")
        self.adapt = (p.gamma, p.theta_min, p.theta_max)
        self.theta0 = p.theta0
        super().__init__(ctx)
        # theta is its state and its telemetry: the state array is the logged view
        view = ctx.telemetry.friction_level
        view[:] = self._theta
        self._theta = view
        self.record = self.record._replace(state=self.record.state._replace(theta=view))
        self.compiled = self.compiled._replace(record=self.record)
