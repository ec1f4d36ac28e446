"""The arm as both 3D logs draw it: the MJCF's geoms per body, cylinders between their pivots.

One home for what the rerun recording (``run.rrd``) and the Foxglove scene of
``run.mcap`` show, so the two cannot drift apart:

* :func:`frame_names`: one frame per MuJoCo body (index 0, MuJoCo's world body, is
  ``"world"``), named after the body;
* :func:`geoms`: every geom of a drawable type (capsule, cylinder, box, plane,
  sphere, ellipsoid; meshes and height fields are not drawn) with its pose in its
  body's frame, its MuJoCo size and colour;
* :func:`cylinders` and :func:`cylinder_segments`: each hydraulic cylinder as a
  barrel from its base pivot and a rod from its rod eye, both along the line
  between the two pivot sites, with lengths from the tendon's stroke limits;
* :func:`sample_rows`: which log rows the 3D data is taken at (the first row of
  each period of ``1 / rate``), so both logs pose the arm at the same instants.

Quaternions are MuJoCo's wxyz here; :func:`xyzw` converts them for rerun and Foxglove.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .base import RunInfo

if TYPE_CHECKING:
    import mujoco

__all__ = ["GEOMETRY_RATE_HZ", "BARREL_RADIUS", "ROD_RADIUS", "PIVOT_RADIUS", "BARREL_RGBA",
           "ROD_RGBA", "PIVOT_RGBA", "Geom", "CylinderDraw", "SceneGeometry", "frame_names",
           "geoms", "cylinders", "scene_geometry", "cylinder_segments", "sample_rows", "xyzw",
           "quat_z_to"]

#: default rate of the 3D data (body poses, cylinders) in both logs, Hz
GEOMETRY_RATE_HZ = 50.0
#: drawn radii of a cylinder's barrel and rod and of its pivot markers, m
BARREL_RADIUS = 0.028
ROD_RADIUS = 0.0125
PIVOT_RADIUS = 0.018
#: their colours, RGBA 0-255
BARREL_RGBA = (51, 89, 178, 255)
ROD_RGBA = (205, 205, 210, 255)
PIVOT_RGBA = (230, 230, 230, 255)


def _kinds() -> dict[int, str]:
    import mujoco

    return {
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
        int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
        int(mujoco.mjtGeom.mjGEOM_BOX): "box",
        int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
        int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
        int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    }


@dataclass(frozen=True)
class Geom:
    """One drawable MJCF geom, in its body's frame.

    ``size`` is MuJoCo's ``geom_size`` (m): capsule and cylinder (radius, half
    length, -), box and ellipsoid half sizes, plane (half x, half y, -; 0 means
    infinite), sphere (radius, -, -). Capsules and cylinders lie along the geom's z
    axis, centred on its origin. ``quat`` is wxyz, ``rgba`` in [0, 1].
    """

    index: int
    body: int
    name: str  # unique among the geoms of its body
    kind: str  # "capsule", "cylinder", "box", "plane", "sphere", "ellipsoid"
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgba: np.ndarray


@dataclass(frozen=True)
class CylinderDraw:
    """A hydraulic cylinder drawn between its pivot sites (site indices of the model).

    ``barrel``/``rod``: drawn lengths (m) from the base pivot and from the rod eye;
    None when the tendon has no stroke limits (then each is drawn to the middle).
    """

    name: str
    base: int
    eye: int
    barrel: float | None
    rod: float | None


def frame_names(m: mujoco.MjModel, info: RunInfo) -> list[str]:
    """One frame name per body, model order: the body's name (``body<i>`` if unnamed)."""
    names = list(info.body_names)
    out = []
    for b in range(m.nbody):
        name = names[b] if b < len(names) else m.body(b).name
        out.append(name or ("world" if b == 0 else f"body{b}"))
    return out


def geoms(m: mujoco.MjModel) -> list[Geom]:
    """Every geom of a drawable type, in model order."""
    out: list[Geom] = []
    used: set[tuple[int, str]] = set()
    kinds = _kinds()
    for g in range(m.ngeom):
        kind = kinds.get(int(m.geom_type[g]))
        if kind is None:
            continue
        body = int(m.geom_bodyid[g])
        name = m.geom(g).name or f"geom{g}"
        if (body, name) in used:
            name = f"{name}_{g}"
        used.add((body, name))
        out.append(Geom(index=g, body=body, name=name, kind=kind,
                        size=m.geom_size[g].astype(float), pos=m.geom_pos[g].astype(float),
                        quat=m.geom_quat[g].astype(float),
                        rgba=np.clip(m.geom_rgba[g].astype(float), 0.0, 1.0)))
    return out


def view_box(m: mujoco.MjModel) -> tuple[np.ndarray, float]:
    """(centre, size) in m of what a 3D view should frame: the moving bodies' geoms and
    every site, at the model's reference pose (qpos0)."""
    import mujoco

    kinds = _kinds()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    pts = [d.site_xpos[i] for i in range(m.nsite)]
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != 0 and int(m.geom_type[g]) in kinds:
            r = float(m.geom_rbound[g]) if m.geom_rbound[g] > 0 else 0.0
            pts += [d.geom_xpos[g] - r, d.geom_xpos[g] + r]
    if not pts:
        return np.zeros(3), 1.0
    pts = np.array(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return 0.5 * (lo + hi), float(max(np.max(hi - lo), 0.3))


def cylinders(m: mujoco.MjModel, info: RunInfo) -> list[CylinderDraw]:
    """The cylinders of the run whose two pivot sites are in the model.

    With stroke limits [l_min, l_max] on the cylinder's tendon, the barrel is drawn
    0.85 l_min long and the rod l_max - 0.85 l_min + 0.1 l_min, so the two overlap at
    every length in the stroke.
    """
    import mujoco

    site_index = {n: i for i, n in enumerate(info.site_names)}
    out = []
    for c, (base, eye) in enumerate(info.cylinder_sites):
        name = info.cylinder_names[c] if c < len(info.cylinder_names) else f"cylinder{c + 1}"
        ib, ie = site_index.get(base), site_index.get(eye)
        if ib is None or ie is None:
            continue
        barrel = rod = None
        tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, name)
        if tid >= 0 and m.tendon_limited[tid] and m.tendon_range[tid, 0] > 0:
            l_min, l_max = (float(v) for v in m.tendon_range[tid])
            barrel = 0.85 * l_min
            rod = l_max - barrel + 0.1 * l_min
        out.append(CylinderDraw(name=name, base=ib, eye=ie, barrel=barrel, rod=rod))
    return out


@dataclass(frozen=True)
class SceneGeometry:
    """What both 3D logs draw of a run's model: its frames (one per body, model order),
    drawable geoms and cylinders (plain data: no MuJoCo needed to use it)."""

    frames: list[str]
    geoms: list[Geom]
    cylinders: list[CylinderDraw]
    view: tuple[tuple[float, float, float], float] = ((0.0, 0.0, 0.0), 1.0)  # view_box

    @property
    def nbody(self) -> int:
        return len(self.frames)


def scene_geometry(info: RunInfo, m: mujoco.MjModel | None = None) -> SceneGeometry:
    """The :class:`SceneGeometry` of a run (its model compiled from ``info.model_xml``
    unless given)."""
    if m is None:
        import mujoco

        m = mujoco.MjModel.from_xml_string(info.model_xml)
    centre, size = view_box(m)
    return SceneGeometry(frames=frame_names(m, info), geoms=geoms(m),
                         cylinders=cylinders(m, info),
                         view=(tuple(float(c) for c in centre), float(size)))


def cylinder_segments(site_xpos: np.ndarray, c: CylinderDraw):
    """Barrel and rod of one cylinder at k instants from the sites' world positions (k, nsite, 3).

    Returns ``(p0, p1, u, barrel, rod)``: base pivot and rod eye (k, 3), the unit
    vector from base to eye (k, 3), and the drawn lengths (k,), each at most the
    pin-to-pin distance: the barrel runs from p0 along u, the rod from p1 along -u.
    """
    p0 = site_xpos[:, c.base, :]
    p1 = site_xpos[:, c.eye, :]
    d = p1 - p0
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-12)[:, None]
    if c.barrel is None:
        lb = lr = 0.5 * length
    else:
        lb = np.minimum(c.barrel, length)
        lr = np.minimum(c.rod, length)
    return p0, p1, u, lb, lr


def sample_rows(time_ns: np.ndarray, rate_hz: float | None,
                last_bucket: int | None) -> tuple[np.ndarray, int | None]:
    """Rows of a block at which the 3D data is taken, and the new ``last_bucket``.

    The first row of each period of ``1 / rate_hz`` (periods counted from t = 0), skipping
    periods already sampled in earlier blocks (``last_bucket``); ``rate_hz`` None or 0:
    every row.
    """
    if not rate_hz:
        return np.arange(len(time_ns)), last_bucket
    period = max(1, round(1e9 / rate_hz))
    bucket = time_ns // period
    sel = np.ones(len(time_ns), dtype=bool)
    sel[1:] = bucket[1:] != bucket[:-1]
    if last_bucket is not None:
        sel &= bucket > last_bucket
    idx = np.flatnonzero(sel)
    if idx.size:
        last_bucket = int(bucket[idx[-1]])
    return idx, last_bucket


def xyzw(wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo wxyz -> xyzw (rerun, Foxglove), any leading shape."""
    wxyz = np.asarray(wxyz, dtype=float)
    return np.concatenate([wxyz[..., 1:4], wxyz[..., 0:1]], axis=-1)


def quat_z_to(u: np.ndarray) -> np.ndarray:
    """xyzw quaternions (k, 4) rotating +z onto the unit vectors u (k, 3)."""
    # the half-way quaternion (z x u, 1 + z.u), normalised; z x u = (-u_y, u_x, 0)
    q = np.empty((u.shape[0], 4))
    q[:, 0] = -u[:, 1]
    q[:, 1] = u[:, 0]
    q[:, 2] = 0.0
    q[:, 3] = 1.0 + u[:, 2]
    q[q[:, 3] < 1e-9] = (1.0, 0.0, 0.0, 0.0)  # u = -z: half turn about x
    q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
    return q
