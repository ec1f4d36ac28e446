"""The arm for Foxglove's 3D panel: frame transforms and scene primitives for ``run.mcap``.

Three channels, protobuf-encoded with Foxglove's own schemas as the ``foxglove-sdk``
package ships them (``foxglove.messages.<Type>.get_schema()`` gives the schema record:
name, encoding ``protobuf``, a serialized FileDescriptorSet; ``.encode()`` gives the
message bytes), so Foxglove recognises them by their exact schema names:

* :data:`TRANSFORMS_TOPIC` (``foxglove.FrameTransforms``), at the scene rate: one
  transform per MuJoCo body except the world body, from frame ``world`` to a frame
  named after the body; translation = the body's world position (``xpos``, m), rotation
  = its orientation (``xquat``, written xyzw as Foxglove expects; MuJoCo's is wxyz).
* :data:`LINKS_TOPIC` (``foxglove.SceneUpdate``), once, at the first log time: one
  entity per drawable MJCF geom, ``frame_id`` = its body's frame, ``frame_locked`` (it
  moves with the frame), ``lifetime`` 0 (forever), id ``<frame>/<geom>``. Boxes are
  cubes, planes thin cubes, cylinders cylinders, capsules a cylinder with a sphere at
  each end, spheres and ellipsoids spheres (with three diameters).
* :data:`CYLINDERS_TOPIC` (``foxglove.SceneUpdate``), at the scene rate: one entity per
  hydraulic cylinder (id = its name) in frame ``world``: the barrel and the rod as
  cylinders between the two pivot sites, and a sphere at each pivot. Each update
  replaces the entity of the same id.

The geometry is that of :mod:`hydrocascade.recorders.geometry`, as in the rerun
recording. The static links are on their own topic so that Foxglove, which on a seek
shows the latest message of each topic, keeps them whatever time is shown.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .._jit import jit
from .base import RunInfo
from .geometry import (
    BARREL_RADIUS,
    BARREL_RGBA,
    PIVOT_RADIUS,
    PIVOT_RGBA,
    ROD_RADIUS,
    ROD_RGBA,
    Geom,
    cylinders,
    frame_names,
    geoms,
    xyzw,
)

__all__ = ["TRANSFORMS_TOPIC", "LINKS_TOPIC", "CYLINDERS_TOPIC", "SCENE_SCHEMAS",
           "WORLD_FRAME", "FoxgloveScene", "scene_schema"]

TRANSFORMS_TOPIC = "/scene/transforms"
LINKS_TOPIC = "/scene/links"
CYLINDERS_TOPIC = "/scene/cylinders"
#: topic -> Foxglove schema name, in channel order
SCENE_SCHEMAS = {
    TRANSFORMS_TOPIC: "foxglove.FrameTransforms",
    LINKS_TOPIC: "foxglove.SceneUpdate",
    CYLINDERS_TOPIC: "foxglove.SceneUpdate",
}
#: the root frame: MuJoCo's world body
WORLD_FRAME = "world"


def _messages():
    import foxglove.messages as fm  # imported on first use: the SDK's native library is large

    return fm


def scene_schema(name: str) -> tuple[str, str, bytes]:
    """(name, encoding, data) of a Foxglove schema, from the foxglove-sdk package."""
    fm = _messages()
    cls = getattr(fm, name.removeprefix("foxglove."))
    schema = cls.get_schema()
    return str(schema.name), str(schema.encoding), bytes(schema.data)


class FoxgloveScene:
    """Encodes the Foxglove messages of one run's arm (see the module docstring)."""

    def __init__(self, m: mujoco.MjModel, info: RunInfo) -> None:
        self.fm = _messages()
        self.frames = frame_names(m, info)
        self.frames[0] = WORLD_FRAME
        self.geoms = geoms(m)
        self.cylinders = cylinders(m, info)
        self.nbody = m.nbody
        # what the compiled encoders need: names as UTF-8 with offsets, the constants
        self._frames_u8, self._frame_off = _strings(self.frames)
        self._cyl_u8, self._cyl_off = _strings([WORLD_FRAME] + [c.name for c in self.cylinders])
        self._cyl_const = np.array(
            [2 * BARREL_RADIUS, 2 * ROD_RADIUS, 2 * PIVOT_RADIUS] +
            [float(c) / 255 for rgba in (BARREL_RGBA, ROD_RGBA, PIVOT_RGBA) for c in rgba])
        self._base = np.array([c.base for c in self.cylinders], dtype=np.int64)
        self._eye = np.array([c.eye for c in self.cylinders], dtype=np.int64)
        self._limited = np.array([c.barrel is not None for c in self.cylinders], dtype=bool)
        self._barrel = np.array([0.0 if c.barrel is None else c.barrel for c in self.cylinders])
        self._rod = np.array([0.0 if c.rod is None else c.rod for c in self.cylinders])
        self._f64 = np.zeros(1)
        self._u8 = self._f64.view(np.uint8)
        self._out: dict[str, np.ndarray] = {}  # one output buffer per message kind
        self._geo: tuple | None = None  # the cylinders' geometry of the sampled rows

    # -- small builders ---------------------------------------------------------
    def _time(self, t_ns: int):
        return self.fm.Timestamp(sec=int(t_ns) // 1_000_000_000, nsec=int(t_ns) % 1_000_000_000)

    def _pose(self, pos, q_xyzw):
        fm = self.fm
        return fm.Pose(position=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
                       orientation=fm.Quaternion(x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2],
                                                 w=q_xyzw[3]))

    def _color(self, rgba, scale: float = 1.0):
        """A Foxglove colour (components in [0, 1]) from RGBA components in [0, scale]."""
        r, g, b, a = (float(c) / scale for c in rgba)
        return self.fm.Color(r=r, g=g, b=b, a=a)

    def _vec(self, x, y, z):
        return self.fm.Vector3(x=float(x), y=float(y), z=float(z))

    # -- the links, once ----------------------------------------------------------
    def _geom_primitives(self, g: Geom) -> dict[str, list]:
        """The primitives of one geom, posed in its body's frame."""
        fm = self.fm
        q = xyzw(g.quat).tolist()
        pos = g.pos
        colour = self._color(g.rgba)
        s = g.size
        if g.kind == "box":
            return {"cubes": [fm.CubePrimitive(pose=self._pose(pos.tolist(), q),
                                               size=self._vec(*(2 * s)), color=colour)]}
        if g.kind == "plane":  # size 0 means infinite: draw 2 m square, 2 mm thick, top at 0
            hx = s[0] if s[0] > 0 else 1.0
            hy = s[1] if s[1] > 0 else 1.0
            return {"cubes": [fm.CubePrimitive(pose=self._pose(self._at(g, (0, 0, -0.001)), q),
                                               size=self._vec(2 * hx, 2 * hy, 0.002),
                                               color=colour)]}
        if g.kind in ("cylinder", "capsule"):
            r, h = float(s[0]), float(s[1])
            out = {"cylinders": [fm.CylinderPrimitive(
                pose=self._pose(pos.tolist(), q), size=self._vec(2 * r, 2 * r, 2 * h),
                bottom_scale=1.0, top_scale=1.0, color=colour)]}
            if g.kind == "capsule":  # a cylinder with a hemisphere (here a sphere) at each end
                out["spheres"] = [fm.SpherePrimitive(pose=self._pose(self._at(g, (0, 0, z)), q),
                                                     size=self._vec(2 * r, 2 * r, 2 * r),
                                                     color=colour) for z in (-h, h)]
            return out
        if g.kind == "sphere":
            d = 2 * float(s[0])
            return {"spheres": [fm.SpherePrimitive(pose=self._pose(pos.tolist(), q),
                                                   size=self._vec(d, d, d), color=colour)]}
        # ellipsoid: a sphere primitive takes three diameters
        return {"spheres": [fm.SpherePrimitive(pose=self._pose(pos.tolist(), q),
                                               size=self._vec(*(2 * s)), color=colour)]}

    @staticmethod
    def _at(g: Geom, local) -> list[float]:
        """A point given in the geom's frame, in its body's frame."""
        out = np.zeros(3)
        mujoco.mju_rotVecQuat(out, np.asarray(local, dtype=float), g.quat)
        return (g.pos + out).tolist()

    def links(self, t_ns: int) -> bytes:
        """The SceneUpdate of every geom, attached to its body's frame, forever."""
        fm = self.fm
        ts = self._time(t_ns)
        forever = fm.Duration(sec=0, nsec=0)
        entities = []
        for g in self.geoms:
            frame = self.frames[g.body]
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id=frame, id=f"{frame}/{g.name}", lifetime=forever,
                frame_locked=True,
                metadata=[fm.KeyValuePair(key="geom", value=g.name),
                          fm.KeyValuePair(key="type", value=g.kind)],
                **self._geom_primitives(g)))
        return fm.SceneUpdate(entities=entities).encode()

    # -- per sample -----------------------------------------------------------------
    def transforms(self, time_ns: np.ndarray, xpos: np.ndarray,
                   xquat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One FrameTransforms message per row: world -> each body (bodies 1..nbody-1).

        Returns ``(buf, ends)``: the messages back to back in ``buf`` (uint8), message i
        ending at ``ends[i]``. The bytes are those of the SDK's
        ``FrameTransforms(...).encode()`` (tests/test_foxglove_scene.py compares them).
        """
        m = time_ns.shape[0]
        cap = m * (self.nbody * (_MAX_TRANSFORM + 2) + int(self._frame_off[-1]) + 16)
        out = self._buffer("transforms", cap)
        ends = np.empty(m, dtype=np.int64)
        _encode_transforms(np.ascontiguousarray(time_ns, dtype=np.int64),
                           np.ascontiguousarray(xpos, dtype=np.float64),
                           np.ascontiguousarray(xquat, dtype=np.float64), self._frames_u8,
                           self._frame_off, out, ends, self._f64, self._u8)
        return out, ends

    def cylinder_updates(self, time_ns: np.ndarray,
                         site_xpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One SceneUpdate per row: each cylinder's barrel, rod and pivots in ``world``.

        Returns ``(buf, ends)`` as :meth:`transforms`; the bytes are those of the SDK's
        ``SceneUpdate(entities=[SceneEntity(...), ...]).encode()``.
        """
        m = time_ns.shape[0]
        if not self.cylinders:  # an update without entities: empty messages
            return self._buffer("samples", 1), np.zeros(m, dtype=np.int64)
        buf, spans = self.samples(np.ascontiguousarray(time_ns, dtype=np.int64),
                                  np.arange(m, dtype=np.int64), None, None,
                                  np.ascontiguousarray(site_xpos, dtype=np.float64))
        return buf, spans[:, 0, 1].copy()

    def samples(self, time_ns: np.ndarray, idx: np.ndarray, xpos: np.ndarray | None,
                xquat: np.ndarray | None,
                site_xpos: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The per-sample messages at rows ``idx`` of a block (its ``time_ns`` and poses,
        C-contiguous): for each row the FrameTransforms (when ``xpos`` and ``xquat`` are
        given), then the cylinders' SceneUpdate (when ``site_xpos`` is given and the arm
        has cylinders), back to back in one buffer (valid until the next call).

        Returns ``(buf, spans)``: message kk of sampled row j is
        ``buf[spans[j, kk, 0]:spans[j, kk, 1]]``, the same bytes as :meth:`transforms` and
        :meth:`cylinder_updates` write.
        """
        m = idx.shape[0]
        nc = len(self.cylinders)
        do_tf = xpos is not None and xquat is not None
        do_cyl = site_xpos is not None and nc > 0
        kinds = int(do_tf) + int(do_cyl)
        geo = self._geo
        if geo is None or geo[0].shape[0] < m:
            geo = self._geo = tuple(np.empty((max(m, 8), nc, w)) for w in (3, 3, 3, 3, 4)) + \
                tuple(np.empty((max(m, 8), nc)) for _ in range(3))
        p0, p1, cb, cr, q, lb, lr, nq = geo
        if do_cyl:
            # cylinder_segments and quat_z_to (geometry.py), compiled with the same
            # operations; the quaternions' norm as quat_z_to takes it (numpy's einsum)
            _cylinder_geometry(site_xpos, idx, self._base, self._eye, self._limited,
                               self._barrel, self._rod, p0, p1, cb, cr, q, lb, lr)
            qq = q[:m].reshape(m * nc, 4)
            nq[:m] = np.sqrt(np.einsum("ij,ij->i", qq, qq)).reshape(m, nc)
        cap = m * ((self.nbody * (_MAX_TRANSFORM + 2) + int(self._frame_off[-1]) + 16) *
                   do_tf + (nc * _MAX_CYLINDER + int(self._cyl_off[-1]) + 16) * do_cyl)
        out = self._buffer("samples", max(cap, 1))
        spans = np.empty((m, kinds, 2), dtype=np.int64)
        empty3 = self._f64.reshape(1, 1, 1)[:0]
        _encode_samples(time_ns, idx, do_tf, do_cyl,
                        xpos if do_tf else empty3, xquat if do_tf else empty3,
                        self._frames_u8, self._frame_off, p0, p1, cb, cr, q, lb, lr, nq,
                        self._cyl_const, self._cyl_u8, self._cyl_off, out, spans, self._f64,
                        self._u8)
        return out, spans

    def _buffer(self, kind: str, n: int) -> np.ndarray:
        """A reused output buffer of at least n bytes (valid until the next call)."""
        buf = self._out.get(kind)
        if buf is None or buf.shape[0] < n:
            buf = self._out[kind] = np.empty(max(n, 2 * (0 if buf is None else buf.shape[0])),
                                              dtype=np.uint8)
        return buf


def _strings(names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """UTF-8 of ``names`` back to back, and the offsets (len(names) + 1) into it."""
    raw = [n.encode("utf-8") for n in names]
    off = np.zeros(len(raw) + 1, dtype=np.int64)
    np.cumsum([len(r) for r in raw], out=off[1:])
    return np.frombuffer(b"".join(raw) or b"\0", dtype=np.uint8).copy(), off


def split(buf: np.ndarray, ends: np.ndarray) -> list[bytes]:
    """The messages of ``(buf, ends)`` (:meth:`FoxgloveScene.transforms`) as bytes."""
    out, a = [], 0
    for e in ends.tolist():
        out.append(buf[a:e].tobytes())
        a = e
    return out


# -- protobuf wire format, compiled ----------------------------------------------------------
# The per-sample messages are written here rather than through the SDK's message objects
# (about 20x faster). The wire format as the SDK writes it (prost): fields in field-number
# order; a scalar equal to its default (0, 0.0 and -0.0, "", false) is left out, NaN is
# written; a sub-message that is set is written even when empty; doubles are fixed 64-bit
# little endian, integers varints, lengths varints. A sub-message is written with two bytes
# reserved for its length and moved down one byte when the length fits one.
_MAX_TRANSFORM = 3 + 13 + 7 + 3 + 3 + 27 + 3 + 36  # per body, besides its frame name
_MAX_CYLINDER = 3 + 13 + 7 + 3 + 2 + 2 * (3 + 72 + 30 + 39) + 2 * (3 + 72 + 30 + 18 + 39)


@jit
def _pb_varint(out, pos, v):
    while v >= 0x80:
        out[pos] = (v & 0x7F) | 0x80
        v >>= 7
        pos += 1
    out[pos] = v
    return pos + 1


@jit
def _pb_double(out, pos, tag, v, f64, u8):
    """A double field (tag: its key byte); left out when 0.0 (or -0.0)."""
    if v == 0.0:
        return pos
    out[pos] = tag
    f64[0] = v
    for b in range(8):
        out[pos + 1 + b] = u8[b]
    return pos + 9


@jit
def _pb_begin(out, pos, tag):
    """Opens a sub-message field; returns where its content starts."""
    out[pos] = tag
    return pos + 3


@jit
def _pb_end(out, start, pos):
    """Closes the sub-message whose content is out[start:pos]; returns the new end."""
    n = pos - start
    if n < 0x80:
        out[start - 2] = n
        for i in range(n):
            out[start - 1 + i] = out[start + i]
        return pos - 1
    if n >= 0x4000:
        raise ValueError("protobuf sub-message longer than 16 kB")
    out[start - 2] = (n & 0x7F) | 0x80
    out[start - 1] = n >> 7
    return pos


@jit
def _pb_string(out, pos, tag, src, a, b):
    """A string field from src[a:b] (UTF-8); left out when empty."""
    n = b - a
    if n == 0:
        return pos
    out[pos] = tag
    pos = _pb_varint(out, pos + 1, n)
    for i in range(n):
        out[pos + i] = src[a + i]
    return pos + n


@jit
def _pb_time(out, pos, tag, t_ns):
    """A Timestamp field (seconds, nanoseconds) from ns."""
    s = _pb_begin(out, pos, tag)
    p = s
    sec = t_ns // 1_000_000_000
    nsec = t_ns - sec * 1_000_000_000
    if sec != 0:
        out[p] = 0x08
        p = _pb_varint(out, p + 1, sec)
    if nsec != 0:
        out[p] = 0x10
        p = _pb_varint(out, p + 1, nsec)
    return _pb_end(out, s, p)


@jit
def _pb_vec3(out, pos, tag, x, y, z, f64, u8):
    """A Vector3 field."""
    s = _pb_begin(out, pos, tag)
    p = _pb_double(out, s, 0x09, x, f64, u8)
    p = _pb_double(out, p, 0x11, y, f64, u8)
    p = _pb_double(out, p, 0x19, z, f64, u8)
    return _pb_end(out, s, p)


@jit
def _pb_vec4(out, pos, tag, x, y, z, w, f64, u8):
    """A Quaternion (x, y, z, w) or Color (r, g, b, a) field."""
    s = _pb_begin(out, pos, tag)
    p = _pb_double(out, s, 0x09, x, f64, u8)
    p = _pb_double(out, p, 0x11, y, f64, u8)
    p = _pb_double(out, p, 0x19, z, f64, u8)
    p = _pb_double(out, p, 0x21, w, f64, u8)
    return _pb_end(out, s, p)


@jit
def _pb_pose(out, pos, tag, px, py, pz, qx, qy, qz, qw, f64, u8):
    """A Pose field: position (Vector3, 1), orientation (Quaternion, 2)."""
    s = _pb_begin(out, pos, tag)
    p = _pb_vec3(out, s, 0x0A, px, py, pz, f64, u8)
    p = _pb_vec4(out, p, 0x12, qx, qy, qz, qw, f64, u8)
    return _pb_end(out, s, p)


@jit
def _transform_msg(out, pos, t, xpos, xquat, i, names, name_off, f64, u8):
    """One FrameTransforms message (row i of xpos, xquat) at out[pos]; returns its end.
    transforms (1) = FrameTransform {timestamp 1, parent 2, child 3, translation 4,
    rotation 5} for bodies 1..; xquat is MuJoCo's wxyz."""
    for b in range(1, xpos.shape[1]):
        s = _pb_begin(out, pos, 0x0A)
        p = _pb_time(out, s, 0x0A, t)
        p = _pb_string(out, p, 0x12, names, name_off[0], name_off[1])
        p = _pb_string(out, p, 0x1A, names, name_off[b], name_off[b + 1])
        p = _pb_vec3(out, p, 0x22, xpos[i, b, 0], xpos[i, b, 1], xpos[i, b, 2], f64, u8)
        p = _pb_vec4(out, p, 0x2A, xquat[i, b, 1], xquat[i, b, 2], xquat[i, b, 3],
                     xquat[i, b, 0], f64, u8)
        pos = _pb_end(out, s, p)
    return pos


@jit
def _encode_transforms(time_ns, xpos, xquat, names, name_off, out, ends, f64, u8):
    """FrameTransforms per row (:func:`_transform_msg`); message i ends at ends[i]."""
    pos = 0
    for i in range(time_ns.shape[0]):
        pos = _transform_msg(out, pos, time_ns[i], xpos, xquat, i, names, name_off, f64, u8)
        ends[i] = pos


@jit
def _cylinder_geometry(sites, idx, base, eye, limited, barrel, rod, p0, p1, cb, cr, q, lb, lr):
    """:func:`~hydrocascade.recorders.geometry.cylinder_segments` and the unnormalised
    :func:`~hydrocascade.recorders.geometry.quat_z_to` of every cylinder at rows ``idx`` of
    ``sites`` (nrows, nsite, 3), with numpy's operations in numpy's order (the norm as
    ``np.linalg.norm`` sums, NaN propagated as ``np.maximum`` and ``np.minimum`` do).
    Out, per sampled row j and cylinder c: pivots p0, p1, barrel and rod centres cb, cr,
    the quaternion q (x, y, z, w) before its normalisation, lengths lb, lr."""
    for j in range(idx.shape[0]):
        i = idx[j]
        for c in range(base.shape[0]):
            for k in range(3):
                p0[j, c, k] = sites[i, base[c], k]
                p1[j, c, k] = sites[i, eye[c], k]
            d0 = p1[j, c, 0] - p0[j, c, 0]
            d1 = p1[j, c, 1] - p0[j, c, 1]
            d2 = p1[j, c, 2] - p0[j, c, 2]
            length = np.sqrt((d0 * d0 + d1 * d1) + d2 * d2)
            den = 1e-12 if length < 1e-12 else length  # np.maximum(length, 1e-12)
            u0, u1, u2 = d0 / den, d1 / den, d2 / den
            if limited[c]:  # np.minimum(barrel, length), np.minimum(rod, length)
                b_ = barrel[c] if barrel[c] <= length else length
                r_ = rod[c] if rod[c] <= length else length
            else:
                b_ = r_ = 0.5 * length
            lb[j, c] = b_
            lr[j, c] = r_
            hb, hr = 0.5 * b_, 0.5 * r_
            cb[j, c, 0] = p0[j, c, 0] + hb * u0
            cb[j, c, 1] = p0[j, c, 1] + hb * u1
            cb[j, c, 2] = p0[j, c, 2] + hb * u2
            cr[j, c, 0] = p1[j, c, 0] - hr * u0
            cr[j, c, 1] = p1[j, c, 1] - hr * u1
            cr[j, c, 2] = p1[j, c, 2] - hr * u2
            w = 1.0 + u2
            if w < 1e-9:  # u = -z: half turn about x
                q[j, c, 0], q[j, c, 1], q[j, c, 2], q[j, c, 3] = 1.0, 0.0, 0.0, 0.0
            else:
                q[j, c, 0], q[j, c, 1], q[j, c, 2], q[j, c, 3] = -u1, u0, 0.0, w


@jit
def _cylinder_msg(out, pos, t, j, p0, p1, cb, cr, q, lb, lr, nq, const, names, name_off,
                  f64, u8):
    """One SceneUpdate message (sampled row j) at out[pos]; returns its end.
    entities (2) = SceneEntity {timestamp 1, frame_id 2, id 3, lifetime 4 (0: forever),
    spheres 9 (the two pivots), cylinders 10 (barrel, rod)} per cylinder, in frame
    ``world`` (names[name_off[0]:name_off[1]]; cylinder c's id is name c + 1). Cylinder c:
    base pivot p0[j, c], rod eye p1[j, c], barrel and rod centres cb, cr, their orientation
    q / nq (xyzw) and lengths lb, lr. const: barrel and rod diameters, pivot diameter, then
    the barrel, rod and pivot colours (RGBA in [0, 1])."""
    db, dr, dp = const[0], const[1], const[2]
    for c in range(p0.shape[1]):
        n = nq[j, c]
        r0, r1, r2, r3 = q[j, c, 0] / n, q[j, c, 1] / n, q[j, c, 2] / n, q[j, c, 3] / n
        s = _pb_begin(out, pos, 0x12)
        p = _pb_time(out, s, 0x0A, t)
        p = _pb_string(out, p, 0x12, names, name_off[0], name_off[1])
        p = _pb_string(out, p, 0x1A, names, name_off[c + 1], name_off[c + 2])
        s2 = _pb_begin(out, p, 0x22)  # lifetime: an empty Duration (0: forever)
        p = _pb_end(out, s2, s2)
        for k in range(2):  # spheres: base pivot, rod eye
            a = p0 if k == 0 else p1
            s2 = _pb_begin(out, p, 0x4A)
            p2 = _pb_pose(out, s2, 0x0A, a[j, c, 0], a[j, c, 1], a[j, c, 2], 0.0, 0.0,
                          0.0, 1.0, f64, u8)
            p2 = _pb_vec3(out, p2, 0x12, dp, dp, dp, f64, u8)
            p2 = _pb_vec4(out, p2, 0x1A, const[11], const[12], const[13], const[14],
                          f64, u8)
            p = _pb_end(out, s2, p2)
        for k in range(2):  # cylinders: barrel, rod
            a = cb if k == 0 else cr
            d = db if k == 0 else dr
            length = lb[j, c] if k == 0 else lr[j, c]
            s2 = _pb_begin(out, p, 0x52)
            p2 = _pb_pose(out, s2, 0x0A, a[j, c, 0], a[j, c, 1], a[j, c, 2], r0, r1, r2, r3,
                          f64, u8)
            p2 = _pb_vec3(out, p2, 0x12, d, d, length, f64, u8)
            p2 = _pb_double(out, p2, 0x19, 1.0, f64, u8)  # bottom_scale
            p2 = _pb_double(out, p2, 0x21, 1.0, f64, u8)  # top_scale
            o = 3 + 4 * k
            p2 = _pb_vec4(out, p2, 0x2A, const[o], const[o + 1], const[o + 2],
                          const[o + 3], f64, u8)
            p = _pb_end(out, s2, p2)
        pos = _pb_end(out, s, p)
    return pos


@jit
def _encode_samples(time_ns, idx, do_tf, do_cyl, xpos, xquat, names, name_off, p0, p1, cb,
                    cr, q, lb, lr, nq, const, cyl_names, cyl_off, out, spans, f64, u8):
    """The messages of each sampled row idx[j]: its FrameTransforms (``do_tf``), then its
    cylinders' SceneUpdate (``do_cyl``; geometry from :func:`_cylinder_geometry`), message
    kk of row j at out[spans[j, kk, 0]:spans[j, kk, 1]]."""
    pos = 0
    for j in range(idx.shape[0]):
        i = idx[j]
        t = time_ns[i]
        kk = 0
        if do_tf:
            spans[j, kk, 0] = pos
            pos = _transform_msg(out, pos, t, xpos, xquat, i, names, name_off, f64, u8)
            spans[j, kk, 1] = pos
            kk += 1
        if do_cyl:
            spans[j, kk, 0] = pos
            pos = _cylinder_msg(out, pos, t, j, p0, p1, cb, cr, q, lb, lr, nq, const,
                                cyl_names, cyl_off, f64, u8)
            spans[j, kk, 1] = pos
