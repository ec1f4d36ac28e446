"""Synthetic runs for the recorder tests (not collected by pytest: no ``test_`` prefix).

The arm is the real rig model (``models/lasship_2dof.xml``) moved along a smooth
joint path with ``mj_kinematics``, so the poses are real MuJoCo poses; every
log field (docs/logs.md) is filled with a deterministic, full-precision array (distinct per
field and element) so that a reader can check values bitwise.

Load it from a test file by path (robust whether or not ``tests`` is a package)::

    synth = load_synthetic()   # see the helper in each test file
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from hydrocascade.recorders.base import JOINT_FIELDS, SCALAR_FIELDS, TOPICS, LogBlock, RunInfo

MODEL_PATH = Path(__file__).resolve().parents[1] / "models" / "lasship_2dof.xml"

# rough magnitudes so the JSON text has realistic lengths (pressures ~1e7 Pa, forces ~1e3 N)
_SCALE = {
    "p_a": 8e6, "p_b": 6e6, "measured_p_a": 8e6, "measured_p_b": 6e6,
    "f_hydraulic": 4e3, "f_hydraulic_desired": 4e3, "f_friction": 3e2, "f_friction_estimate": 3e2,
    "y": 0.1, "ydot": 0.05, "z": 1e-5, "z_estimate": 1e-5, "valve_command": 5.0, "spool": 5.0,
    "opening": 0.8, "lyapunov_V": 50.0,
}


# the state channels as docs/logs.md lists them, written out independently of the code
CONTRACT = {
    "/arm/state": ["q", "qdot", "q_desired", "qdot_desired", "qddot_desired", "q_error",
                   "qdot_error", "s0"],
    "/cylinder/state": ["y", "ydot", "p_a", "p_b", "f_hydraulic", "f_friction", "z",
                        "valve_command", "spool", "opening"],
    "/controller/state": ["f_hydraulic_desired", "f_friction_estimate", "z_estimate",
                          "lyapunov_V", "lyapunov_V_mechanical", "lyapunov_V_observer",
                          "lyapunov_V_force", "lyapunov_V_mechanical_scaled",
                          "lyapunov_V_observer_scaled", "lyapunov_V_force_scaled",
                          "lyapunov_V_rate", "stability_alpha", "stability_D_bar",
                          "stability_rho_norm", "stability_residual_bound", "measured_q",
                          "measured_qdot", "measured_p_a", "measured_p_b"],
}


def make_info(scenario: str = "synthetic", log_rate_hz: float = 1000.0) -> RunInfo:
    xml = MODEL_PATH.read_text()
    m = mujoco.MjModel.from_xml_string(xml)
    body_names = [m.body(i).name for i in range(m.nbody)]
    site_names = [m.site(i).name for i in range(m.nsite)]
    cylinder_names = [m.tendon(i).name for i in range(m.ntendon)]
    cylinder_sites = []
    for i in range(m.ntendon):
        adr = m.tendon_adr[i]
        first, last = m.wrap_objid[adr], m.wrap_objid[adr + m.tendon_num[i] - 1]
        cylinder_sites.append((site_names[first], site_names[last]))
    return RunInfo(
        scenario=scenario,
        joint_names=[m.joint(i).name for i in range(m.njnt)],
        cylinder_names=cylinder_names,
        config_toml=('[run]\nscenario = "synthetic"\nduration = 2.0\n\n'
                     '[controller.gains]\nK_D = 250.0\n'),
        model_xml=xml,
        body_names=body_names,
        site_names=site_names,
        cylinder_sites=cylinder_sites,
        version="0.1.0",
        mujoco_version=mujoco.__version__,
        created_utc="2025-01-01T00:00:00Z",
        log_rate_hz=log_rate_hz,
    )


def _field_values(fi: int, name: str, t: np.ndarray, n: int | None) -> np.ndarray:
    scale = _SCALE.get(name, 1.0)
    if n is None:
        return scale * (1.0 + np.sin(2 * np.pi * 0.37 * t + 0.1 * fi)) ** 2
    j = np.arange(n)
    phase = 2 * np.pi * (0.3 + 0.07 * fi) * t[:, None] + 0.9 * j + 0.2 * fi
    return scale * np.sin(phase) + 1e-3 * (fi + 1)


def make_blocks(info: RunInfo, duration: float = 2.0, block_s: float = 0.05) -> list[LogBlock]:
    """``duration`` seconds at ``info.log_rate_hz``, cut into blocks of ``block_s``."""
    m = mujoco.MjModel.from_xml_string(info.model_xml)
    d = mujoco.MjData(m)
    dt_ns = round(1e9 / info.log_rate_hz)
    k_total = round(duration * info.log_rate_hz)
    time_ns = np.arange(k_total, dtype=np.int64) * dt_ns
    t = time_ns * 1e-9
    nj, nc = len(info.joint_names), len(info.cylinder_names)
    # smooth joint path
    q = np.stack([0.4 * np.sin(2 * np.pi * 0.5 * t + 0.3 * j) + 0.2 for j in range(nj)], axis=1)
    topics: dict[str, dict[str, np.ndarray]] = {}
    fi = 0
    for topic, fields in TOPICS.items():
        topics[topic] = {}
        for name in fields:
            if name in SCALAR_FIELDS:
                arr = _field_values(fi, name, t, None)
            else:
                arr = _field_values(fi, name, t, nj if name in JOINT_FIELDS else nc)
            topics[topic][name] = np.ascontiguousarray(arr, dtype=np.float64)
            fi += 1
    topics["/arm/state"]["q"] = q
    body_xpos = np.empty((k_total, m.nbody, 3))
    body_xquat = np.empty((k_total, m.nbody, 4))
    site_xpos = np.empty((k_total, m.nsite, 3))
    for i in range(k_total):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        body_xpos[i] = d.xpos
        body_xquat[i] = d.xquat
        site_xpos[i] = d.site_xpos
    rows = max(1, round(block_s * info.log_rate_hz))
    blocks = []
    for a in range(0, k_total, rows):
        b = min(k_total, a + rows)
        blocks.append(LogBlock(
            time_ns=time_ns[a:b].copy(),
            topics={tp: {f: v[a:b].copy() for f, v in fs.items()} for tp, fs in topics.items()},
            poses={"body_xpos": body_xpos[a:b].copy(), "body_xquat": body_xquat[a:b].copy(),
                   "site_xpos": site_xpos[a:b].copy()},
        ))
    return blocks


def concat(blocks: list[LogBlock]) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """The whole run as (time_ns, topics), for comparisons."""
    time_ns = np.concatenate([b.time_ns for b in blocks])
    topics = {tp: {f: np.concatenate([b.topics[tp][f] for b in blocks]) for f in fs}
              for tp, fs in blocks[0].topics.items()}
    return time_ns, topics


def with_rows(info: RunInfo, blocks: list[LogBlock]) -> list[LogBlock]:
    """The same blocks as the simulation hands them over: each with its values as one
    row array (``LogBlock.rows`` in the run's ``row_layout``) whose views the fields are."""
    from hydrocascade.recorders.base import row_layout, row_views

    nj, nc = len(info.joint_names), len(info.cylinder_names)
    ncol = info.fields.layout(nj, nc)[0]
    layout = row_layout(info.fields, nj, nc)
    out = []
    for b in blocks:
        rows = np.empty((len(b), ncol))
        for topic, name, c, width in layout:
            if width is None:
                rows[:, c] = b.topics[topic][name]
            else:
                rows[:, c:c + width] = b.topics[topic][name]
        out.append(LogBlock(time_ns=b.time_ns.copy(), topics=row_views(rows, layout),
                            poses={k: v.copy() for k, v in b.poses.items()}, rows=rows,
                            layout=layout))
    return out
