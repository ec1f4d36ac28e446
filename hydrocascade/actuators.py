"""The per-step plant update of the hydraulic cylinders: valve -> pressures -> forces.

Every MuJoCo step the loop reads y and dy/dt of each cylinder and calls
:func:`plant_step` (with :attr:`Actuators.record`), which advances, over the step dt
with y and dy/dt held:

1. the compression of the oil by the piston since the last step, exactly:
   with constant beta, dp/dt = -beta (dV/dt) / V integrates to
   p <- p - beta ln(V(y_now) / V(y_before)) on the stroke MuJoCo actually moved,
2. the spool u_s toward the held command u (first-order lag, exact),
3. the opening x = dead_zone(u_s) (the overlap belongs to the spool), averaged
   exactly over the step for the flows (``hydraulics.mean_opening``),
4. the valve flows into the chambers (linearly implicit Euler, the cavitation
   floor) and the leakage across the piston (exact, conservative),
5. the bristle state z of LuGre-Dupont friction (exact exponential),

and returns the load force f_L = f_H - f_f (paper Eq. 3) that MuJoCo applies
along the cylinder's tendon during the step.

Why the compression term is split off: integrating -beta A dy/dt / V with the
velocity at the start of the step lets the pressure lag the volume by one step;
with the oil stiffness varying along the stroke that pumps energy into a
closed, frictionless arm at a rate proportional to dt (measured: 4.6 %/s of the
oscillation energy at dt = 0.1 ms). With the exact update the closed chambers
are a position-dependent spring, MuJoCo's semi-implicit Euler is then
symplectic, and energy is conserved (tests/test_plant.py). The flows, which are
inputs, are advanced first and the updated f_H and f_f act over the step.

The kernel is compiled by numba; all equations come from
:mod:`hydrocascade.friction` and :mod:`hydrocascade.hydraulics` (the chamber volumes,
Eq. 6, the direction of the parameter set and its pressure scaling included), except the
closed-chamber compression of step 1 (:func:`compress`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import friction as fr
from . import hydraulics as hy
from ._jit import jit_hot
from .config import Config, cylinder_sections, piston_areas

# columns of the per-cylinder parameter table
(A_A, A_B, STROKE, V_A0, V_B0, BETA, C_LI, P_MIN,
 P_S, P_R, K_A, K_B, TAU, U_LO, U_HI, U_MAX, DP_E) = range(17)
N_CYL_PARAMS = 17
# friction table (2 directions, n, 7)
S0, S1, S2, FC, FS, VS, ZBA = range(7)
# pressure-dependence vector
PD_ON, PD_REF, PD_K0, PD_K1, PD_KC = range(5)
# per-cylinder outputs
OUT_FH, OUT_FF, OUT_X, OUT_FL = range(4)
# friction model of a cylinder (``friction.model``; ``friction.enabled = false``: none)


FM_NONE, FM_VISCOUS, FM_LUGRE, FM_LUGRE_DUPONT = range(4)
FRICTION_MODELS = {"none": FM_NONE, "viscous": FM_VISCOUS, "lugre": FM_LUGRE,
                   "lugre_dupont": FM_LUGRE_DUPONT}


def _names(cylinders) -> list:
    """Cylinder names for the per-cylinder tables (an int n: n cylinders of the rig-wide
    sections)."""
    return [None] * cylinders if isinstance(cylinders, int) else list(cylinders)


def cylinder_table(cfg: Config, cylinders) -> np.ndarray:
    """(n, 17) table of cylinder and valve parameters, SI (columns A_A ... DP_E), one row
    per cylinder (its own ``cylinders.NAME`` table over the rig-wide sections)."""
    names = _names(cylinders)
    out = np.zeros((len(names), N_CYL_PARAMS))
    for r, name in enumerate(names):
        c, v, _ = cylinder_sections(cfg, name)
        A_a, A_b = piston_areas(c)
        row = out[r]
        row[[A_A, A_B, STROKE, V_A0, V_B0, BETA, C_LI, P_MIN]] = (
            A_a, A_b, c.stroke, c.dead_volume_a, c.dead_volume_b, c.bulk_modulus, c.leakage,
            c.cavitation_pressure)
        row[[P_S, P_R, K_A, K_B, TAU, U_LO, U_HI, U_MAX, DP_E]] = (
            v.supply_pressure, v.tank_pressure, v.k_a, v.k_b, v.spool_time_constant,
            v.deadzone_lower, v.deadzone_upper, v.command_limit, v.dp_regularisation)
    return out


def friction_table(cfg: Config, cylinders) -> np.ndarray:
    """(2, n, 7) LuGre-Dupont parameters: [0] the '+' set (dy/dt >= 0), [1] the '-' set.

    Plain LuGre has no break-away deflection: its z_ba column is -1 (Dupont's alpha = 1,
    :func:`hydrocascade.friction.dupont_alpha`).
    """
    names = _names(cylinders)
    out = np.zeros((2, len(names), 7))
    for r, name in enumerate(names):
        f = cylinder_sections(cfg, name)[2]
        for k, s in enumerate((f.plus, f.minus)):
            zba = (fr.breakaway_deflection(s.breakaway_ratio, s.F_c, s.sigma0)
                   if f.model == "lugre_dupont" else -1.0)
            out[k, r, :] = (s.sigma0, s.sigma1, s.sigma2, s.F_c, s.F_s, s.v_s, zba)
    return out


def friction_modes(cfg: Config, cylinders) -> np.ndarray:
    """(n,) friction model code of each cylinder (FM_NONE ... FM_LUGRE_DUPONT)."""
    out = []
    for name in _names(cylinders):
        f = cylinder_sections(cfg, name)[2]
        out.append(FRICTION_MODELS[f.model] if f.enabled else FM_NONE)
    return np.array(out, dtype=np.int64)


def pressure_table(cfg: Config) -> np.ndarray:
    p = cfg.friction.pressure
    return np.array([1.0 if p.enabled else 0.0, p.p_ref, p.k_sigma0, p.k_sigma1, p.k_F_c])


@jit_hot
def direction_params(fric, pdep, i, v, p_a, p_b):
    """The friction parameters (s0, s1, s2, F_c, F_s, v_s, z_ba) of cylinder i for velocity v.

    The set of v's direction (:func:`hydrocascade.friction.select_direction`), scaled with
    the mean chamber pressure (p_a + p_b) / 2 (Pa) when ``pdep`` switches the pressure
    dependence on (:func:`hydrocascade.friction.pressure_scaled`).
    """
    d = fr.select_direction(v)
    s0 = fric[d, i, S0]
    s1 = fric[d, i, S1]
    s2 = fric[d, i, S2]
    fc = fric[d, i, FC]
    fs = fric[d, i, FS]
    if pdep[PD_ON] > 0.5:
        pm = 0.5 * (p_a + p_b)
        s0, s1, fc, fs = fr.pressure_scaled(
            s0, s1, fc, fs, fr.pressure_scale(pm, pdep[PD_REF], pdep[PD_K0]),
            fr.pressure_scale(pm, pdep[PD_REF], pdep[PD_K1]),
            fr.pressure_scale(pm, pdep[PD_REF], pdep[PD_KC]))
    return s0, s1, s2, fc, fs, fric[d, i, VS], fric[d, i, ZBA]


@jit_hot
def compress(p, V_new, V_old, beta, p_min):
    """Exact pressure change of a closed chamber whose volume goes V_old -> V_new (Pa).

    dp/dt = -beta (dV/dt) / V with constant beta gives p - beta ln(V_new / V_old);
    the cavitation floor p_min bounds it from below.
    """
    return max(p - beta * math.log(V_new / V_old), p_min)


# coupling of the plant to MuJoCo's step (``simulation.coupling``)
COUPLING_FIRST, COUPLING_SECOND = 0, 1
COUPLINGS = {"first_order": COUPLING_FIRST, "second_order": COUPLING_SECOND}
# columns of the per-cylinder history of the second-order coupling
H_Y, H_V, H_FH, H_FF, H_STEPS, H_F0 = range(6)
# columns of the state at the end of a second-order step (committed by plant_commit)
E_PA, E_PB, E_US, E_Z = range(4)
# columns of the second-order step's work table
W_VH, W_KACC, W_V0, W_F0, W_FPREV, W_DW = range(6)


class PlantRecord(NamedTuple):
    """What :func:`plant_step` needs: the parameters and the state of every cylinder (SI).

    Parameters: ``nsub`` hydraulic sub-steps per call (per half step with the second-order
    coupling); ``cyl`` (n, 17) cylinder and valve table (columns A_A ... DP_E); ``fric``
    (2, n, 7) friction sets; ``pdep`` the pressure dependence; ``fmode`` (n,) friction model
    per cylinder (FM_*); ``coupling`` COUPLING_FIRST or COUPLING_SECOND. State, updated in
    place: ``p_a``, ``p_b`` (Pa), ``u_s`` (V), ``z`` (m), ``y_prev`` (m, the stroke the
    pressures belong to); output ``out`` (n, 4): f_H, f_f, opening x, f_L. The
    second-order coupling's own state: ``hist`` (n, 6) the stroke at the last step, the
    stroke rate over the last step, the rising halves of the hat-weighted f_H and f_f of
    the last step, the number of steps taken and the force at the last step's start
    (columns H_Y ... H_F0); ``end`` (n, 4) the state
    at the end of the step (p_a, p_b, u_s, z), which :func:`plant_commit` makes current;
    the arm's mobility at the last step, set by the loop (zeros: unknown, the kinematics are
    then extrapolated from the strokes alone): ``mob`` (n, n) the stroke accelerations per
    unit cylinder force J-bar M^-1 J-bar^T (1/kg), ``mob_q`` (n, nv) the joint accelerations
    per unit cylinder force (rows of M^-1 J-bar^T), ``jrow`` (n, nv) J-bar's rows (work);
    ``qv`` (nv,) MuJoCo's joint velocities at the last step; ``work`` (n, 6) the step's
    scratch (columns W_VH ... W_DW); ``qwork`` (3, nv) the loop's scratch over the degrees
    of freedom; ``contact`` (1,) 1 when the last step's kick included constraint forces
    (set by the loop: the kinematics then fall back to the last step's mean velocity).
    """

    nsub: int
    p_a: np.ndarray
    p_b: np.ndarray
    u_s: np.ndarray
    z: np.ndarray
    y_prev: np.ndarray
    cyl: np.ndarray
    fric: np.ndarray
    pdep: np.ndarray
    fmode: np.ndarray
    out: np.ndarray
    coupling: int
    hist: np.ndarray
    end: np.ndarray
    mob: np.ndarray
    mob_q: np.ndarray
    jrow: np.ndarray
    qv: np.ndarray
    work: np.ndarray
    qwork: np.ndarray
    contact: np.ndarray


@jit_hot
def plant_step(y, ydot, u, dt, plant):
    """Advance every cylinder's p_a, p_b, u_s, z over the MuJoCo step dt; forces into ``out``.

    ``plant``: a :class:`PlantRecord`; y, ydot, u: (n,) MuJoCo's stroke (m) and stroke
    velocity (m/s) after ``mj_step1``, and the held valve command (V). The coupling
    (``plant.coupling``) is :func:`plant_step_first_order` or
    :func:`plant_step_second_order`; call :func:`plant_commit` once the state at the start
    of the step has been logged.
    """
    if plant.coupling == COUPLING_SECOND:
        plant_step_second_order(y, ydot, u, dt, plant)
    else:
        plant_step_first_order(y, ydot, u, dt, plant)


@jit_hot
def plant_commit(plant):
    """Make the state at the end of the step current (second-order coupling; else nothing).

    The loop calls it after the log row of the step: the row shows the state at the step's
    start, and the controller's next sample measures the state at the next step's start.
    """
    if plant.coupling != COUPLING_SECOND:
        return
    end = plant.end
    for i in range(plant.p_a.shape[0]):
        plant.p_a[i] = end[i, E_PA]
        plant.p_b[i] = end[i, E_PB]
        plant.u_s[i] = end[i, E_US]
        plant.z[i] = end[i, E_Z]


@jit_hot
def plant_step_first_order(y, ydot, u, dt, plant):
    """The first-order coupling: over dt with y and dy/dt held (the module docstring).

    y, ydot, u: (n,) stroke (m), velocity (m/s) and held valve command (V) at the start
    of the step. y_prev: (n,) the stroke at the previous call (updated to y). fmode: (n,)
    friction model of each cylinder (FM_*): none, viscous (sigma2 v), LuGre, LuGre-Dupont.
    out: (n, 4) columns f_H, f_f, opening x, f_L = f_H - f_f (N, N, 1, N).
    """
    nsub, p_a, p_b, u_s, z, y_prev, cyl, fric, pdep, fmode, out = plant[:11]
    n = y.shape[0]
    h = dt / nsub
    for i in range(n):
        v = ydot[i]
        stroke = cyl[i, STROKE]
        yi = min(max(y[i], 0.0), stroke)
        yo = min(max(y_prev[i], 0.0), stroke)
        y_prev[i] = y[i]
        s0, s1, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, v, p_a[i], p_b[i])
        # 1. compression by the stroke actually travelled since the last step
        v_a, v_b = hy.chamber_volumes(yi, cyl[i, A_A], cyl[i, A_B], stroke, cyl[i, V_A0],
                                      cyl[i, V_B0])
        v_a_old, v_b_old = hy.chamber_volumes(yo, cyl[i, A_A], cyl[i, A_B], stroke,
                                              cyl[i, V_A0], cyl[i, V_B0])
        pa = compress(p_a[i], v_a, v_a_old, cyl[i, BETA], cyl[i, P_MIN])
        pb = compress(p_b[i], v_b, v_b_old, cyl[i, BETA], cyl[i, P_MIN])
        us = u_s[i]
        z0 = z[i]
        zi = z0
        x = 0.0
        bristles = fmode[i] >= FM_LUGRE
        decays = hy.lag_decays(h, cyl[i, TAU])  # the sub-steps' equal decays, computed once
        # and their equal leakage factors (the volumes are held over the step)
        leak = hy.leakage_transfer(v_a, v_b, cyl[i, BETA], cyl[i, C_LI], h)
        for _ in range(nsub):
            # the opening averaged over the sub-step, exact for the lagging spool
            x_mean, us = hy.spool_over_step(us, u[i], h, cyl[i, TAU], cyl[i, U_LO],
                                            cyl[i, U_HI], cyl[i, U_MAX], decays)
            x = hy.dead_zone(us, cyl[i, U_LO], cyl[i, U_HI], cyl[i, U_MAX])
            # 2. valve flows (the motion term is in step 1: ydot = 0 here) ...
            pa, pb = hy.pressure_step(yi, 0.0, pa, pb, x_mean, h, cyl[i, A_A], cyl[i, A_B],
                                      stroke, cyl[i, V_A0], cyl[i, V_B0], cyl[i, BETA],
                                      0.0, cyl[i, P_S], cyl[i, P_R], cyl[i, K_A],
                                      cyl[i, K_B], cyl[i, DP_E], cyl[i, P_MIN])
            # ... and leakage across the piston, exact and conservative
            pa, pb = hy.leakage_step_transfer(pa, pb, v_a, v_b, cyl[i, BETA], leak)
            if bristles:
                zi = fr.bristle_step(zi, v, v, abs(v), h, s0, fr.g_ss(v, fc, fs, vs), zba)
        p_a[i] = pa
        p_b[i] = pb
        u_s[i] = us
        f_h = hy.hydraulic_force(pa, pb, cyl[i, A_A], cyl[i, A_B])
        f_f = 0.0
        if bristles:
            z[i] = zi
            # Eq. 6 with the step-mean dz/dt
            f_f = fr.friction_force(zi, zi - z0, dt, v, s0, s1, s2)
        elif fmode[i] == FM_VISCOUS:
            f_f = s2 * v
        out[i, OUT_FH] = f_h
        out[i, OUT_FF] = f_f
        out[i, OUT_X] = x
        out[i, OUT_FL] = f_h - f_f



@jit_hot
def _instant_friction(fmode, fric, pdep, i, z, v, p_a, p_b):
    """Cylinder i's friction force (N) at the bristle state z (m) and velocity v (m/s):
    Eq. 6 with the instantaneous dz/dt (:func:`hydrocascade.friction.bristle_rate`)."""
    if fmode[i] == FM_NONE:
        return 0.0
    s0, s1, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, v, p_a, p_b)
    if fmode[i] == FM_VISCOUS:
        return s2 * v
    zdot = fr.bristle_rate(z, v, v, abs(v), s0, fr.g_ss(v, fc, fs, vs), zba)
    return fr.friction_force(z, zdot, 1.0, v, s0, s1, s2)


@jit_hot
def _mean_speed(v_a, v_b, v_m):
    """Mean of |v| over a sub-step on which v runs from v_a to v_b (m/s), v_m at its middle:
    |v_m| unless v reverses inside the sub-step, then (v_a^2 + v_b^2) / (2 |v_b - v_a|)
    (exact for v linear in time: the reversal is located inside the sub-step)."""
    if (v_a > 0.0 and v_b < 0.0) or (v_a < 0.0 and v_b > 0.0):
        return (v_a * v_a + v_b * v_b) / (2.0 * abs(v_b - v_a))
    return abs(v_m)


@jit_hot
def plant_step_second_order(y, ydot, u, dt, plant):
    """The second-order coupling: the plant sub-stepped on the stroke MuJoCo is moving along.

    MuJoCo's semi-implicit Euler step is the leapfrog (Stormer-Verlet) scheme: positions
    at the step times t_k, the velocity between them, and the force applied in step k acts
    on the velocity from t_k - dt/2 to t_k + dt/2. The exact motion obeys
    y_{k+1} - 2 y_k + y_{k-1} = integral of the acceleration weighted by the hat function
    max(0, dt - |t - t_k|) over [t_k - dt, t_k + dt], so the force that makes the step
    exact is the hat-weighted mean of the force over that interval: the rising half from
    the last step, the falling half from this one. For every cylinder:

    1. the kinematics at t_k: the stroke rate over the last step (y_k - y_{k-1}) / dt,
       the last step's stroke acceleration, and (with the arm's mobility ``mob``, set by
       the loop) the velocity at t_k, the acceleration that the force at t_k gives and the
       jerk of the force's change; y(s) = y_k + v s + a s^2 / 2 + j s^3 / 6 over the step
       (the first step, and a step after a kick with constraint forces: the last velocity
       alone);
    2. the state at t_k (computed by the last step on the predicted stroke) is brought to
       the stroke MuJoCo reached: the closed-chamber compression between the two strokes,
       exactly (:func:`compress`);
    3. ``nsub`` sub-steps of h = dt / nsub: the spool (exact lag), the mean opening over
       the sub-step (exact for the lagging spool across the dead-zone edges,
       ``hydraulics.mean_opening``), the compression to the stroke at the sub-step's
       middle, half the leakage, the valve flows (exponential Rosenbrock-Euler,
       ``hydraulics.pressure_step_exponential``), half the leakage, the compression to the
       stroke at its end (a symmetric splitting: second order); the bristles with the
       velocity at the sub-step's middle (``friction.bristle_step_midpoint``: alpha at the
       middle, so the break-away through Dupont's stiction band is located inside the
       sub-step);
    4. f_H and f_f (Eq. 6 with the sub-step's mean dz/dt) at the ends of each sub-step,
       taken linear between them and weighted by the hat exactly: the force applied (the
       first step, whose velocity is MuJoCo's at t_0: the falling half and half the force
       at t_0, exact for a start in equilibrium), and the rising half for the next step.

    ``out`` gets the applied f_H, f_f, f_L and the mean opening over the step; the state at
    t_k stays in ``p_a``, ``p_b``, ``u_s``, ``z`` (for the log), the state at t_k + dt goes
    into ``end`` (:func:`plant_commit`), and ``y_prev`` is the stroke at t_k + dt that state
    belongs to (the end of y(s)).
    """
    (nsub, p_a, p_b, u_s, z, y_prev, cyl, fric, pdep, fmode, out, _c, hist, end, mob,
     _mq, _jr, _qv, wk, _qw, contact) = plant
    n = y.shape[0]
    h = dt / nsub
    first = hist[0, H_STEPS] == 0.0
    smooth = contact[0] == 0.0  # the last kick had no constraint forces
    # 1. kinematics at t_k, and 2. the state at t_k on the stroke MuJoCo reached
    for i in range(n):
        yk = y[i]
        if first:
            vh = ydot[i]
            kacc = 0.0
            dw = 0.0
        else:
            vh = (yk - hist[i, H_Y]) / dt
            kacc = (vh - hist[i, H_V]) / dt
            dw = (hist[i, H_FH] - hist[i, H_FF]) - 0.5 * out[i, OUT_FL]
        wk[i, W_VH] = vh
        wk[i, W_KACC] = kacc
        wk[i, W_DW] = dw
        wk[i, W_FPREV] = out[i, OUT_FL]
        stroke = cyl[i, STROKE]
        yc = min(max(yk, 0.0), stroke)
        yo = min(max(y_prev[i], 0.0), stroke)
        va, vb = hy.chamber_volumes(yc, cyl[i, A_A], cyl[i, A_B], stroke, cyl[i, V_A0],
                                    cyl[i, V_B0])
        va_o, vb_o = hy.chamber_volumes(yo, cyl[i, A_A], cyl[i, A_B], stroke, cyl[i, V_A0],
                                        cyl[i, V_B0])
        p_a[i] = compress(p_a[i], va, va_o, cyl[i, BETA], cyl[i, P_MIN])
        p_b[i] = compress(p_b[i], vb, vb_o, cyl[i, BETA], cyl[i, P_MIN])
    for i in range(n):
        v0 = wk[i, W_VH]
        if not first and smooth:
            # v(t_k) = (y_k - y_{k-1}) / dt + the ramp-weighted acceleration of the last step
            corr = 0.0
            for j in range(n):
                corr += mob[i, j] * wk[j, W_DW]
            v0 += dt * (0.5 * wk[i, W_KACC] + corr)
        wk[i, W_V0] = v0
        wk[i, W_F0] = (hy.hydraulic_force(p_a[i], p_b[i], cyl[i, A_A], cyl[i, A_B])
                       - _instant_friction(fmode, fric, pdep, i, z[i], v0, p_a[i], p_b[i]))
    # 3. the sub-steps of each cylinder
    for i in range(n):
        stroke = cyl[i, STROKE]
        A_a = cyl[i, A_A]
        A_b = cyl[i, A_B]
        V_a0 = cyl[i, V_A0]
        V_b0 = cyl[i, V_B0]
        beta = cyl[i, BETA]
        p_min = cyl[i, P_MIN]
        yk = y[i]
        v0 = wk[i, W_V0]
        acc = 0.0
        jerk = 0.0
        if not first and smooth:
            acc = wk[i, W_KACC]
            for j in range(n):
                acc += mob[i, j] * (wk[j, W_F0] - wk[j, W_FPREV])
                jerk += mob[i, j] * (wk[j, W_F0] - hist[j, H_F0]) / dt
        pa = p_a[i]
        pb = p_b[i]
        yc = min(max(yk, 0.0), stroke)
        va, vb = hy.chamber_volumes(yc, A_a, A_b, stroke, V_a0, V_b0)
        us = u_s[i]
        zi = z[i]
        bristles = fmode[i] >= FM_LUGRE
        viscous = fmode[i] == FM_VISCOUS
        fh0 = hy.hydraulic_force(pa, pb, A_a, A_b)
        x_sum = 0.0
        s = 0.0
        fh_down = 0.0
        ff_down = 0.0
        fh_up = 0.0
        ff_up = 0.0
        tau = cyl[i, TAU]
        decays = hy.lag_decays(h, tau)  # the sub-steps' equal decays, computed once
        for _ in range(nsub):
            sm = s + 0.5 * h
            s1 = s + h
            ym = min(max(yk + sm * (v0 + sm * (0.5 * acc + sm * jerk / 6.0)), 0.0), stroke)
            yb = min(max(yk + s1 * (v0 + s1 * (0.5 * acc + s1 * jerk / 6.0)), 0.0), stroke)
            vm = v0 + sm * (acc + 0.5 * jerk * sm)
            x_mean, us = hy.spool_over_step(us, u[i], h, tau, cyl[i, U_LO], cyl[i, U_HI],
                                            cyl[i, U_MAX], decays)
            x_sum += x_mean
            vam, vbm = hy.chamber_volumes(ym, A_a, A_b, stroke, V_a0, V_b0)
            pa = compress(pa, vam, va, beta, p_min)
            pb = compress(pb, vbm, vb, beta, p_min)
            # half the leakage on either side of the flows (the same volumes, once)
            leak = hy.leakage_transfer(vam, vbm, beta, cyl[i, C_LI], 0.5 * h)
            pa, pb = hy.leakage_step_transfer(pa, pb, vam, vbm, beta, leak)
            pa, pb = hy.pressure_step_exponential(
                ym, 0.0, pa, pb, x_mean, h, A_a, A_b, stroke, V_a0, V_b0, beta, 0.0,
                cyl[i, P_S], cyl[i, P_R], cyl[i, K_A], cyl[i, K_B], cyl[i, DP_E], p_min)
            pa, pb = hy.leakage_step_transfer(pa, pb, vam, vbm, beta, leak)
            va, vb = hy.chamber_volumes(yb, A_a, A_b, stroke, V_a0, V_b0)
            pa = compress(pa, va, vam, beta, p_min)
            pb = compress(pb, vb, vbm, beta, p_min)
            fh1 = hy.hydraulic_force(pa, pb, A_a, A_b)
            # the friction force at the sub-step's ends (Eq. 6 with its mean dz/dt)
            ff0 = 0.0
            ff1 = 0.0
            va_ = v0 + s * (acc + 0.5 * jerk * s)  # the velocity at the sub-step's ends
            vb_ = v0 + s1 * (acc + 0.5 * jerk * s1)
            if bristles:
                s0, s1_, s2, fc, fs, vs, zba = direction_params(fric, pdep, i, vm, pa, pb)
                z0 = zi
                zi = fr.bristle_step_midpoint(zi, vm, vm, _mean_speed(va_, vb_, vm), h, s0,
                                              fr.g_ss(vm, fc, fs, vs), zba)
                ff0 = fr.friction_force(z0, zi - z0, h, va_, s0, s1_, s2)
                ff1 = fr.friction_force(zi, zi - z0, h, vb_, s0, s1_, s2)
            elif viscous:
                s2 = fric[fr.select_direction(vm), i, S2]
                ff0 = s2 * va_
                ff1 = s2 * vb_
            # the hat's weights of a force linear over the sub-step, exactly: s / dt (rising,
            # for the next step) and 1 - s / dt (falling, this step's)
            c_all = h / dt
            c_a = c_all * (0.5 * s + h / 6.0) / dt
            c_b = c_all * (0.5 * s + h / 3.0) / dt
            up_h = c_a * fh0 + c_b * fh1
            up_f = c_a * ff0 + c_b * ff1
            fh_up += up_h
            ff_up += up_f
            fh_down += 0.5 * c_all * (fh0 + fh1) - up_h
            ff_down += 0.5 * c_all * (ff0 + ff1) - up_f
            fh0 = fh1
            s = s1
        # 4. the force applied: the rising half of the hat (last step) and its falling half
        if first:
            # MuJoCo's velocity is the one at t_0 and the step adds the whole of the other
            # forces: exact for a start in equilibrium, where they balance the force at t_0
            f_h = fh_down + 0.5 * hy.hydraulic_force(p_a[i], p_b[i], A_a, A_b)
            f_f = ff_down + 0.5 * (hy.hydraulic_force(p_a[i], p_b[i], A_a, A_b)
                                   - wk[i, W_F0])
        else:
            f_h = hist[i, H_FH] + fh_down
            f_f = hist[i, H_FF] + ff_down
        hist[i, H_FH] = fh_up
        hist[i, H_FF] = ff_up
        hist[i, H_Y] = yk
        hist[i, H_V] = wk[i, W_VH]
        out[i, OUT_FH] = f_h
        out[i, OUT_FF] = f_f
        out[i, OUT_X] = x_sum / nsub
        out[i, OUT_FL] = f_h - f_f
        end[i, E_PA] = pa
        end[i, E_PB] = pb
        end[i, E_US] = us
        end[i, E_Z] = zi
        # the stroke the end state belongs to
        y_prev[i] = yk + dt * (v0 + dt * (0.5 * acc + dt * jerk / 6.0))
    for i in range(n):
        hist[i, H_STEPS] += 1.0
        hist[i, H_F0] = wk[i, W_F0]


@jit_hot
def plant_sync(y, plant):
    """Bring the state at the step's start to the strokes y (m) MuJoCo reached (the
    second-order coupling; else nothing): the closed-chamber compression from the
    predicted stroke ``y_prev``, exactly. The loop calls it before a controller sample, so
    that the sensors measure the pressures on the actual stroke."""
    if plant.coupling != COUPLING_SECOND:
        return
    cyl = plant.cyl
    for i in range(y.shape[0]):
        stroke = cyl[i, STROKE]
        yc = min(max(y[i], 0.0), stroke)
        yo = min(max(plant.y_prev[i], 0.0), stroke)
        if yc == yo:
            continue
        va, vb = hy.chamber_volumes(yc, cyl[i, A_A], cyl[i, A_B], stroke, cyl[i, V_A0],
                                    cyl[i, V_B0])
        va_o, vb_o = hy.chamber_volumes(yo, cyl[i, A_A], cyl[i, A_B], stroke, cyl[i, V_A0],
                                        cyl[i, V_B0])
        plant.p_a[i] = compress(plant.p_a[i], va, va_o, cyl[i, BETA], cyl[i, P_MIN])
        plant.p_b[i] = compress(plant.p_b[i], vb, vb_o, cyl[i, BETA], cyl[i, P_MIN])
        plant.y_prev[i] = y[i]


class Actuators:
    """The hydraulic plant of all active cylinders: its state and its per-step update.

    State (arrays over cylinders, SI): ``p_a``, ``p_b`` (Pa), ``u_s`` (V), ``z`` (m).
    """

    def __init__(self, cfg: Config, cylinders, n_dof: int = 0):
        """``cylinders``: the cylinder names (each with its own parameters), or a count;
        ``n_dof``: the arm's number of degrees of freedom (MuJoCo's nv; 0: the plant alone,
        its second-order coupling then extrapolates the strokes without the arm's mobility)."""
        n = self.n = len(_names(cylinders))
        self.cyl = cylinder_table(cfg, cylinders)
        self.fric = friction_table(cfg, cylinders)
        self.fmode = friction_modes(cfg, cylinders)
        self.pdep = pressure_table(cfg)
        self.nsub = int(cfg.simulation.hydraulic_substeps)
        self.coupling = COUPLINGS[cfg.simulation.coupling]
        self.hist = np.zeros((n, 6))
        self.end = np.zeros((n, 4))
        self.mob = np.zeros((n, n))
        self.mob_q = np.zeros((n, n_dof))
        self.jrow = np.zeros((n, n_dof))
        self.qv = np.zeros(n_dof)
        self.work = np.zeros((n, 6))
        self.qwork = np.zeros((3, n_dof))
        self.contact = np.zeros(1)
        self.p_a = np.zeros(n)
        self.p_b = np.zeros(n)
        self.u_s = np.zeros(n)
        self.z = np.zeros(n)
        self.y_prev = np.full(n, np.nan)  # stroke at the last step (set by set_state)
        self.out = np.zeros((n, 4))

    @property
    def A_a(self) -> np.ndarray:
        return self.cyl[:, A_A]

    @property
    def A_b(self) -> np.ndarray:
        return self.cyl[:, A_B]

    def set_state(self, p_a, p_b, u_s=0.0, z=0.0, y=None) -> None:
        """Set the plant state; ``y`` (m) is the stroke the pressures belong to."""
        if y is not None:
            self.y_prev[:] = y
        self.p_a[:] = p_a
        self.p_b[:] = p_b
        self.u_s[:] = u_s
        self.z[:] = z
        self.hist[:] = 0.0  # the second-order coupling starts afresh
        self.end[:, E_PA], self.end[:, E_PB] = self.p_a, self.p_b
        self.end[:, E_US], self.end[:, E_Z] = self.u_s, self.z
        self.out[:, OUT_FH] = self.A_a * self.p_a - self.A_b * self.p_b
        self.out[:, OUT_FF] = 0.0
        self.out[:, OUT_X] = 0.0
        self.out[:, OUT_FL] = self.out[:, OUT_FH]

    @property
    def record(self) -> PlantRecord:
        """The arrays :func:`plant_step` works on (views of this object's state, not copies):
        the compiled loop calls ``plant_step(y, ydot, u, dt, actuators.record)``."""
        return PlantRecord(self.nsub, self.p_a, self.p_b, self.u_s, self.z, self.y_prev,
                           self.cyl, self.fric, self.pdep, self.fmode, self.out, self.coupling,
                           self.hist, self.end, self.mob, self.mob_q, self.jrow, self.qv,
                           self.work, self.qwork, self.contact)

    def equilibrium_pressures(self, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Chamber pressures that hold ``force`` with the valve closed and no leakage flow.

        Equal pressures p = f / (A_a - A_b) where that lies above the cavitation floor and
        below supply; otherwise (a double-rod cylinder among them) the rod side is set to
        half supply and the cap side balances the force (leakage then drifts slowly).
        """
        A_a, A_b = self.A_a, self.A_b
        with np.errstate(divide="ignore", invalid="ignore"):  # a double-rod cylinder: A_a = A_b
            p = force / (A_a - A_b)
        p_min, p_s = self.cyl[:, P_MIN], self.cyl[:, P_S]
        ok = (p > p_min) & (p < p_s)
        p_b = np.where(ok, p, 0.5 * p_s)
        p_a = np.where(ok, p, (force + A_b * p_b) / A_a)
        return np.clip(p_a, p_min, p_s), np.clip(p_b, p_min, p_s)
