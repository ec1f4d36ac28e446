"""A user controller in a file: a PD law on the cylinder lengths, in both forms.

Run it (from the repository root):

    hydrocascade simulate --set controller.kind=examples/pd_cylinder.py:CylinderPD
    hydrocascade simulate --set controller.kind=examples/pd_cylinder.py:CylinderPDCompiled

or put ``kind = "pd_cylinder.py:CylinderPD"`` under ``[controller]`` of a configuration
file next to this one (a relative path is taken relative to the configuration file), and
its gains under ``[controller.params]``. Per sample, with J0 = dy/dq at the initial
reference pose of the controller's own model (a constant, so this is a linear PD):

    e_y = J0 (q_d - q)                              cylinder length error [m]
    edot_y = J0 qdot_d - ydot                       its rate [m/s]
    u = clip(K_p e_y + K_d edot_y, -u_max, u_max)   valve command [V]

Both classes log the same telemetry (``length_error``, ``length_rate_error``) under
``/controller/state``. ``CylinderPD`` runs in Python at every sample (simple to change,
slow); ``CylinderPDCompiled`` is the same law as a compiled kernel that the loop calls
inline (docs/controllers.md measures both).
"""

from typing import NamedTuple

import numpy as np

from hydrocascade.controllers import Compiled, CompiledController, TelemetryField, kernel
from hydrocascade.model import Dynamics
from hydrocascade.trajectory import reference_at_kernel

TELEMETRY = (
    TelemetryField("length_error", "m", "cylinder", "J0 (q_d - q), the cylinder length error"),
    TelemetryField("length_rate_error", "m/s", "cylinder", "J0 qdot_d - ydot"),
)


def _gains(ctx):
    p = dict(ctx.params)  # [controller.params], as given (this class declares no Params)
    unknown = set(p) - {"K_p", "K_d"}
    if unknown:
        raise ValueError(f"unknown parameters {sorted(unknown)} (allowed: K_p, K_d)")
    return float(p.get("K_p", 3000.0)), float(p.get("K_d", 20.0))


def _jbar0(ctx) -> np.ndarray:
    """dy/dq of the controller's own model at the initial reference pose."""
    dyn = Dynamics(ctx.model())
    dyn.set_state(ctx.reference.evaluate(0.0)[0], np.zeros(ctx.n_joints))
    return np.ascontiguousarray(dyn.jbar())


class CylinderPD:
    """The PD law in Python, called at every sample."""

    telemetry_fields = TELEMETRY

    def __init__(self, ctx):
        self.K_p, self.K_d = _gains(ctx)
        self.J0 = _jbar0(ctx)
        self.ref = ctx.reference
        self.limit = ctx.command_limit
        self.tel = ctx.telemetry

    def reset(self, t, meas):
        pass

    def update(self, t, meas):
        r = self.ref.evaluate(t)
        e_y = self.J0 @ (r[0] - meas.q)
        edot_y = self.J0 @ r[1] - meas.ydot
        self.tel.length_error[:] = e_y
        self.tel.length_rate_error[:] = edot_y
        return np.clip(self.K_p * e_y + self.K_d * edot_y, -self.limit, self.limit)


class PDRecord(NamedTuple):
    traj: np.ndarray  # the reference's kernel parameters
    ref: np.ndarray  # (4, n_joints) work array for the reference
    J0: np.ndarray  # (n_cyl, n_joints)
    gains: np.ndarray  # K_p [V/m], K_d [V s/m]
    limit: np.ndarray  # command limit per cylinder [V]
    e_y: np.ndarray  # telemetry views
    edot_y: np.ndarray


@kernel
def pd_update(t, meas, rec, u):
    reference_at_kernel(t, rec.traj, rec.ref)
    nj = meas.q.shape[0]
    for i in range(u.shape[0]):
        e = 0.0
        ed = 0.0
        for j in range(nj):
            e += rec.J0[i, j] * (rec.ref[0, j] - meas.q[j])
            ed += rec.J0[i, j] * rec.ref[1, j]
        ed -= meas.ydot[i]
        rec.e_y[i] = e
        rec.edot_y[i] = ed
        u[i] = min(max(rec.gains[0] * e + rec.gains[1] * ed, -rec.limit[i]), rec.limit[i])


class CylinderPDCompiled(CompiledController):
    """The same PD law as a compiled kernel (the loop calls it inline)."""

    telemetry_fields = TELEMETRY

    def __init__(self, ctx):
        K_p, K_d = _gains(ctx)
        tel = ctx.telemetry
        self.compiled = Compiled(pd_update, PDRecord(
            np.asarray(ctx.reference.kernel_params(), dtype=float), np.zeros((4, ctx.n_joints)),
            _jbar0(ctx), np.array([K_p, K_d]), ctx.command_limit, tel.length_error,
            tel.length_rate_error))
