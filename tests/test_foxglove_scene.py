"""The 3D scene in run.mcap for Foxglove, checked against Foxglove's own schema definitions.

Every message of the scene channels is decoded with the protobuf descriptors that the
foxglove-sdk package ships (``foxglove.messages.<Type>.get_schema()``) through Google's
``protobuf`` library, not through project code, and must use nothing but the schema's
fields (no unknown fields, byte-exact re-encoding). Then the frames must be consistent:
every transform's child is a body of the MJCF, every entity's frame exists, and the
transforms at time t are the body poses logged at t.
"""

from __future__ import annotations

import struct

import foxglove.messages as fm
import mujoco
import numpy as np
import pytest
import synthetic_run as synth  # tests/synthetic_run.py (pytest puts tests/ on sys.path)
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

DURATION = 2.0
SCENE = {  # topic -> Foxglove schema name (the names Foxglove's 3D panel looks for)
    "/scene/transforms": "foxglove.FrameTransforms",
    "/scene/links": "foxglove.SceneUpdate",
    "/scene/cylinders": "foxglove.SceneUpdate",
}


def _message_class(schema_name: str):
    """A protobuf class for a Foxglove schema, from the SDK's shipped FileDescriptorSet."""
    schema = getattr(fm, schema_name.removeprefix("foxglove.")).get_schema()
    assert schema.name == schema_name and schema.encoding == "protobuf"
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(bytes(schema.data)).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _no_unknown_fields(msg, where="") -> None:
    assert len(UnknownFieldSet(msg)) == 0, f"unknown fields in {where or msg.DESCRIPTOR.name}"
    for fd, value in msg.ListFields():
        if fd.message_type is None:
            continue
        items = value if fd.is_repeated else [value]
        for i, item in enumerate(items):
            _no_unknown_fields(item, f"{where}.{fd.name}[{i}]")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=DURATION, block_s=0.05)
    path = tmp_path_factory.mktemp("scene") / "run.mcap"
    rec = McapRecorder(path)
    rec.open(info)
    for b in blocks:
        rec.write(b)
    rec.close("ok")
    time_ns, _topics = synth.concat(blocks)
    poses = {k: np.concatenate([b.poses[k] for b in blocks]) for k in blocks[0].poses}
    classes = {name: _message_class(name) for name in set(SCENE.values())}
    decoded: dict[str, list] = {t: [] for t in SCENE}
    raw: dict[str, list] = {t: [] for t in SCENE}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(topics=list(SCENE)):
            msg = classes[schema.name].FromString(message.data)
            decoded[channel.topic].append((message.log_time, msg))
            raw[channel.topic].append((schema, channel, message))
    m = mujoco.MjModel.from_xml_string(info.model_xml)
    return {"path": path, "info": info, "summary": summary, "decoded": decoded, "raw": raw,
            "time_ns": time_ns, "poses": poses, "model": m}


def _ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


# -- Foxglove's schemas -----------------------------------------------------------------

def test_scene_channels_carry_foxglove_schemas_verbatim(run):
    summary = run["summary"]
    by_topic = {ch.topic: ch for ch in summary.channels.values()}
    for topic, name in SCENE.items():
        ch = by_topic[topic]
        assert ch.message_encoding == "protobuf", topic
        schema = summary.schemas[ch.schema_id]
        sdk = getattr(fm, name.removeprefix("foxglove.")).get_schema()
        assert (schema.name, schema.encoding) == (name, "protobuf"), topic
        assert schema.data == bytes(sdk.data), f"{topic}: not the SDK's {name} schema"


def test_every_scene_message_is_valid_against_foxglove_schema(run):
    n = 0
    for topic, items in run["raw"].items():
        assert items, f"no messages on {topic}"
        for (schema, _channel, message), (log_time, msg) in zip(items, run["decoded"][topic],
                                                                strict=True):
            _no_unknown_fields(msg, topic)
            # every byte is the schema's: decoding and re-encoding gives the message back
            assert msg.SerializeToString(deterministic=True) == message.data, topic
            assert message.publish_time == log_time
            n += 1
            if schema.name == "foxglove.FrameTransforms":
                assert len(msg.transforms) > 0
                for tf in msg.transforms:
                    assert 0 <= tf.timestamp.nanos < 1_000_000_000
                    assert _ns(tf.timestamp) == log_time
                    q = tf.rotation
                    assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1.0) < 1e-9
                continue
            assert len(msg.entities) > 0 and len(msg.deletions) == 0
            for e in msg.entities:
                assert 0 <= e.timestamp.nanos < 1_000_000_000
                assert _ns(e.timestamp) == log_time
                assert e.HasField("lifetime") and _ns(e.lifetime) == 0, "lifetime 0: forever"
                assert e.id and e.frame_id
                prims = [*e.cubes, *e.cylinders, *e.spheres]
                assert prims, e.id
                for p in prims:
                    q = p.pose.orientation
                    assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1.0) < 1e-9
                    assert p.size.x > 0 and p.size.y > 0 and p.size.z > 0, e.id
                    c = p.color
                    assert all(0.0 <= v <= 1.0 for v in (c.r, c.g, c.b)) and c.a > 0
    stats = run["summary"].statistics
    ids = {ch.id for ch in run["summary"].channels.values() if ch.topic in SCENE}
    assert n == sum(stats.channel_message_counts[i] for i in ids)


# -- the compiled encoder against the SDK's own message objects -----------------------------

def _sdk_transforms(scene, time_ns, xpos, xquat) -> list[bytes]:
    """FrameTransforms built from the SDK's message classes, as the recorder first did."""
    from hydrocascade.recorders.geometry import xyzw

    pos, rot = xpos[:, 1:, :].tolist(), xyzw(xquat[:, 1:, :]).tolist()
    out = []
    for i, t in enumerate(time_ns.tolist()):
        ts = fm.Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)
        out.append(fm.FrameTransforms(transforms=[
            fm.FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=child,
                              translation=fm.Vector3(x=p[0], y=p[1], z=p[2]),
                              rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))
            for child, p, q in zip(scene.frames[1:], pos[i], rot[i], strict=True)]).encode())
    return out


def _sdk_cylinders(scene, time_ns, site_xpos) -> list[bytes]:
    """The cylinders' SceneUpdate built from the SDK's message classes."""
    from hydrocascade.recorders import geometry as g

    V, Q, P = fm.Vector3, fm.Quaternion, fm.Pose

    def colour(rgba):
        r, gr, b, a = (float(c) / 255 for c in rgba)
        return fm.Color(r=r, g=gr, b=b, a=a)

    parts = []
    for c in scene.cylinders:
        p0, p1, u, lb, lr = g.cylinder_segments(site_xpos, c)
        parts.append((c.name, p0.tolist(), p1.tolist(), (p0 + 0.5 * lb[:, None] * u).tolist(),
                      (p1 - 0.5 * lr[:, None] * u).tolist(), g.quat_z_to(u).tolist(),
                      lb.tolist(), lr.tolist()))
    bc, rc, pc = colour(g.BARREL_RGBA), colour(g.ROD_RGBA), colour(g.PIVOT_RGBA)
    ident = Q(x=0.0, y=0.0, z=0.0, w=1.0)
    dp = 2 * g.PIVOT_RADIUS
    db, dr = 2 * g.BARREL_RADIUS, 2 * g.ROD_RADIUS
    out = []
    for i, t in enumerate(time_ns.tolist()):
        ts = fm.Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)
        entities = []
        for name, p0, p1, cb, cr, q, lb, lr in parts:
            rot = Q(x=q[i][0], y=q[i][1], z=q[i][2], w=q[i][3])

            def cyl(c, d, length, col, rot=rot):
                return fm.CylinderPrimitive(
                    pose=P(position=V(x=c[0], y=c[1], z=c[2]), orientation=rot),
                    size=V(x=d, y=d, z=length), bottom_scale=1.0, top_scale=1.0, color=col)

            def pivot(c):
                return fm.SpherePrimitive(pose=P(position=V(x=c[0], y=c[1], z=c[2]),
                                                 orientation=ident),
                                          size=V(x=dp, y=dp, z=dp), color=pc)
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id="world", id=name, lifetime=fm.Duration(sec=0, nsec=0),
                frame_locked=False,
                cylinders=[cyl(cb[i], db, lb[i], bc), cyl(cr[i], dr, lr[i], rc)],
                spheres=[pivot(p0[i]), pivot(p1[i])]))
        out.append(fm.SceneUpdate(entities=entities).encode())
    return out


def _scene(info):
    from hydrocascade.recorders.foxglove_scene import FoxgloveScene

    return FoxgloveScene(mujoco.MjModel.from_xml_string(info.model_xml), info)


def test_the_file_holds_the_sdk_encoding_of_every_sample(run):
    """The recorder writes the scene with its own compiled protobuf writer: each message is
    byte for byte what the SDK's message objects encode for the same poses."""
    scene = _scene(run["info"])
    t = np.array([m.log_time for _s, _c, m in run["raw"]["/scene/transforms"]])
    rows = np.searchsorted(run["time_ns"], t)
    assert np.array_equal(run["time_ns"][rows], t)
    p = run["poses"]
    want = _sdk_transforms(scene, t, p["body_xpos"][rows], p["body_xquat"][rows])
    assert [m.data for _s, _c, m in run["raw"]["/scene/transforms"]] == want
    want = _sdk_cylinders(scene, t, p["site_xpos"][rows])
    assert [m.data for _s, _c, m in run["raw"]["/scene/cylinders"]] == want


def test_the_compiled_encoder_is_the_sdk_encoding_at_awkward_values():
    """Zeros and -0.0 (left out, as the SDK leaves them out), NaN and infinities (written),
    whole seconds, 0 ns, large times, long and non-ASCII names."""
    from hydrocascade.recorders.foxglove_scene import split

    info = synth.make_info()
    info = type(info)(**{**info.__dict__, "body_names": [
        n if i != 1 else "ß-" + "long" * 40 for i, n in enumerate(info.body_names)]})
    scene = _scene(info)
    rng = np.random.default_rng(7)
    m = 40
    t = np.concatenate([[0, 1, 999_999_999, 1_000_000_000, 4_000_000_000_123,
                         2**32 * 1_000_000_000 - 1], rng.integers(0, 10**13, m - 6)])
    xpos = rng.standard_normal((m, scene.nbody, 3)) * 10.0 ** rng.integers(-8, 4, (m, 1, 1))
    xquat = rng.standard_normal((m, scene.nbody, 4))
    xpos[::3] = 0.0
    xpos[1::5, :, 1] = -0.0
    xquat[2::4, :, 2] = -0.0
    xquat[5, 1] = (1.0, 0.0, 0.0, 0.0)
    xpos[7, 1] = (np.nan, np.inf, -np.inf)
    assert split(*scene.transforms(t, xpos, xquat)) == _sdk_transforms(scene, t, xpos, xquat)
    sites = rng.standard_normal((m, len(info.site_names), 3))
    sites[::4] = 0.0  # both pivots at one point
    sites[3, :, 2] = -0.0
    sites[9, :, :] = sites[9, :1, :]  # zero-length cylinders
    got = split(*scene.cylinder_updates(t, sites))
    assert got == _sdk_cylinders(scene, t, sites)


def test_the_scene_samples_the_rows_sample_rows_picks():
    """The MCAP recorder picks the scene's rows with a compiled copy of
    geometry.sample_rows (the rows the rerun recording poses the arm at): the same rows
    for any cut of the run into blocks and any rate."""
    from hydrocascade.recorders.geometry import sample_rows
    from hydrocascade.recorders.mcap_log import _sample_rows

    rng = np.random.default_rng(3)
    for rate, step in ((50.0, 1_000_000), (50.0, 125_000), (30.0, 7_000_000), (1000.0, 999_999)):
        t = np.cumsum(rng.integers(1, 3, 4000)) * step
        cuts = np.sort(rng.choice(np.arange(1, t.size), 40, replace=False))
        last_np = last_c = None
        for part in np.split(t, cuts):
            want, last_np = sample_rows(part, rate, last_np)
            idx = np.empty(part.size, dtype=np.int64)
            n, new = _sample_rows(part, max(1, round(1e9 / rate)), last_c is not None,
                                  0 if last_c is None else last_c, idx)
            last_c = int(new) if n else last_c
            assert idx[:n].tolist() == want.tolist()
            assert last_c == last_np


# -- frames -------------------------------------------------------------------------------

def test_one_transform_per_body_from_world(run):
    info = run["info"]
    bodies = info.body_names[1:]
    for _t, msg in run["decoded"]["/scene/transforms"]:
        assert [tf.child_frame_id for tf in msg.transforms] == bodies
        assert {tf.parent_frame_id for tf in msg.transforms} == {"world"}


def test_entity_frames_exist(run):
    frames = {"world"}
    for _t, msg in run["decoded"]["/scene/transforms"]:
        frames |= {tf.child_frame_id for tf in msg.transforms}
    for topic in ("/scene/links", "/scene/cylinders"):
        for _t, msg in run["decoded"][topic]:
            for e in msg.entities:
                assert e.frame_id in frames, (topic, e.id, e.frame_id)


def test_transforms_are_the_logged_body_poses_at_50_hz(run):
    time_ns, poses = run["time_ns"], run["poses"]
    items = run["decoded"]["/scene/transforms"]
    t = np.array([lt for lt, _ in items], dtype=np.int64)
    assert len(t) == round(DURATION * 50)
    assert np.array_equal(t, np.arange(len(t)) * 20_000_000), "the row at each 20 ms"
    rows = np.searchsorted(time_ns, t)
    assert np.array_equal(time_ns[rows], t)
    for (_lt, msg), r in zip(items, rows, strict=True):
        for b, tf in enumerate(msg.transforms, start=1):
            p, q = tf.translation, tf.rotation
            assert np.array_equal([p.x, p.y, p.z], poses["body_xpos"][r, b])
            w, x, y, z = poses["body_xquat"][r, b]  # MuJoCo wxyz; Foxglove has named x, y, z, w
            assert np.array_equal([q.x, q.y, q.z, q.w], [x, y, z, w])


def test_links_once_at_the_start_in_their_body_frames(run):
    (item,) = run["decoded"]["/scene/links"]
    log_time, msg = item
    assert log_time == run["time_ns"][0] == 0
    m = run["model"]
    by_id = {e.id: e for e in msg.entities}
    assert len(by_id) == len(msg.entities), "entity ids are unique"
    assert len(msg.entities) == m.ngeom  # every geom of the rig is of a drawable type
    for e in msg.entities:
        assert e.frame_locked, f"{e.id} must move with its frame"
    # link1: a capsule (radius 0.03, half length 0.3) along its frame's z axis, as a
    # cylinder with a sphere at each end
    e = by_id["link1/link1"]
    assert e.frame_id == "link1"
    (cyl,) = e.cylinders
    assert (cyl.size.x, cyl.size.y, cyl.size.z) == pytest.approx((0.06, 0.06, 0.6))
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "link1")
    assert [cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z] == \
        pytest.approx(m.geom_pos[g].tolist())
    ends = sorted(np.array([s.pose.position.x, s.pose.position.y, s.pose.position.z])
                  @ _axis(m, g) for s in e.spheres)
    centre = m.geom_pos[g] @ _axis(m, g)
    assert ends == pytest.approx([centre - 0.3, centre + 0.3])
    assert by_id["world/pedestal"].cubes and by_id["world/column"].cylinders
    assert by_id["world/floor"].cubes  # the plane as a thin cube


def _axis(m, g) -> np.ndarray:
    """The geom's z axis in its body frame."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, m.geom_quat[g])
    return mat.reshape(3, 3)[:, 2]


def test_cylinders_between_their_pivots_at_50_hz(run):
    info, time_ns, sites = run["info"], run["time_ns"], run["poses"]["site_xpos"]
    site = {n: i for i, n in enumerate(info.site_names)}
    items = run["decoded"]["/scene/cylinders"]
    t = np.array([lt for lt, _ in items], dtype=np.int64)
    assert np.array_equal(t, np.array([lt for lt, _ in run["decoded"]["/scene/transforms"]]))
    rows = np.searchsorted(time_ns, t)
    for (_lt, msg), r in zip(items, rows, strict=True):
        assert [e.id for e in msg.entities] == info.cylinder_names
        for e, (base, eye) in zip(msg.entities, info.cylinder_sites, strict=True):
            assert e.frame_id == "world"
            p0, p1 = sites[r, site[base]], sites[r, site[eye]]
            u = (p1 - p0) / np.linalg.norm(p1 - p0)
            barrel, rod = e.cylinders
            for prim, start, sign in ((barrel, p0, 1.0), (rod, p1, -1.0)):
                centre = np.array([prim.pose.position.x, prim.pose.position.y,
                                   prim.pose.position.z])
                q = prim.pose.orientation
                axis = _rotate_z([q.x, q.y, q.z, q.w])
                assert np.allclose(axis, u, atol=1e-12), "cylinder axis along the pivots"
                # each starts at its own pivot and runs towards the other one
                assert np.allclose(centre - sign * 0.5 * prim.size.z * u, start, atol=1e-12)
            pin = np.linalg.norm(p1 - p0)
            assert barrel.size.z <= pin + 1e-9 and rod.size.z <= pin + 1e-9
            assert barrel.size.z + rod.size.z >= pin - 1e-9, "together they span the pins"
            pivots = [[s.pose.position.x, s.pose.position.y, s.pose.position.z]
                      for s in e.spheres]
            assert np.allclose(pivots, [p0, p1])


def _rotate_z(xyzw) -> np.ndarray:
    x, y, z, w = xyzw
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.array([w, x, y, z]))
    return mat.reshape(3, 3)[:, 2]


# -- the file around them -------------------------------------------------------------------

def test_chunks_in_log_time_order_and_message_indexes_exact(run):
    """Each chunk's records are in log-time order; every index entry points at its message."""
    summary = run["summary"]
    data = run["path"].read_bytes()
    dctx = zstandard.ZstdDecompressor()
    seen = 0
    for ci in summary.chunk_indexes:
        # the chunk record: opcode, length, start, end, uncompressed size, crc, compression,
        # compressed size, records
        o = ci.chunk_start_offset + 9
        t0, t1, usize, _crc = struct.unpack_from("<QQQI", data, o)
        o += 28
        (clen,) = struct.unpack_from("<I", data, o)
        o += 4 + clen
        (csize,) = struct.unpack_from("<Q", data, o)
        o += 8
        body = dctx.decompress(data[o:o + csize], max_output_size=usize)
        times = []
        pos = 0
        while pos < len(body):
            op, length = struct.unpack_from("<BQ", body, pos)
            assert op == 0x05
            times.append(struct.unpack_from("<Q", body, pos + 9 + 6)[0])
            pos += 9 + length
        assert times == sorted(times) and (times[0], times[-1]) == (t0, t1)
        for cid, offset in ci.message_index_offsets.items():
            op, _len, ch, nbytes = struct.unpack_from("<BQHI", data, offset)
            assert op == 0x07 and ch == cid
            entries = np.frombuffer(data, dtype="<u8", count=nbytes // 8,
                                    offset=offset + 15).reshape(-1, 2)
            for log_time, rec in entries.tolist():
                op, _length, mch = struct.unpack_from("<BQH", body, rec)
                assert (op, mch) == (0x05, cid)
                assert struct.unpack_from("<Q", body, rec + 9 + 6)[0] == log_time
                seen += 1
    assert seen == summary.statistics.message_count


def test_stream_reading_sees_the_same_scene(run):
    with open(run["path"], "rb") as f:
        channels = {}
        n = {t: 0 for t in SCENE}
        for r in StreamReader(f).records:
            kind = type(r).__name__
            if kind == "Channel":
                channels[r.id] = r.topic
            elif kind == "Message" and channels.get(r.channel_id) in SCENE:
                n[channels[r.channel_id]] += 1
    assert n == {t: len(v) for t, v in run["decoded"].items()}


def test_without_the_scene(tmp_path):
    from hydrocascade.logs import load_run
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path, scene=False)
    rec.open(info)
    for b in synth.make_blocks(info, duration=0.3):
        rec.write(b)
    rec.close("ok")
    with open(path, "rb") as f:
        topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    assert topics == {"/arm/state", "/cylinder/state", "/controller/state"}
    assert load_run(path).other_topics == {}


def test_load_run_leaves_the_scene_out_and_names_it(run):
    from hydrocascade.logs import load_run

    log = load_run(run["path"])
    assert set(log.topics) == {"/arm/state", "/cylinder/state", "/controller/state"}
    assert log.other_topics == SCENE
    assert np.array_equal(log.time_ns, run["time_ns"])


def test_a_real_run_directory_has_the_scene(tmp_path):
    from hydrocascade.config import load_config
    from hydrocascade.runner import run_to_directory

    cfg = load_config(overrides=["simulation.duration=0.2"])
    run_to_directory(cfg, tmp_path / "run", rerun=False)
    with open(tmp_path / "run" / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {ch.topic: summary.statistics.channel_message_counts[ch.id]
              for ch in summary.channels.values()}
    assert counts["/scene/links"] == 1
    assert counts["/scene/transforms"] == counts["/scene/cylinders"] == 10  # 0.2 s at 50 Hz
    assert counts["/arm/state"] == 200


def test_another_foxglove_decoder_reads_the_transforms(run):
    """rerun's MCAP reader has its own decoder of Foxglove's schemas: it sees the same frames."""
    import pyarrow as pa
    from rerun.chunk import McapReader

    assert "foxglove" in McapReader.available_decoders()
    reader = McapReader(run["path"], include_topic_regex=["/scene/transforms"])
    t, child, parent, quat, trans = [], [], [], [], []
    for c in reader.stream().to_chunks():
        rb = c.to_record_batch()
        if c.entity_path != "/scene/transforms" or "Transform3D:child_frame" not in rb.schema.names:
            continue
        t.append(rb.column("message_log_time").cast(pa.int64()).to_numpy())
        child += rb.column("Transform3D:child_frame").to_pylist()
        parent += rb.column("Transform3D:parent_frame").to_pylist()
        quat += rb.column("Transform3D:quaternion").to_pylist()
        trans += rb.column("Transform3D:translation").to_pylist()
    t = np.concatenate(t)
    # one row per transform: each body at each 20 ms
    bodies = run["info"].body_names
    assert len(t) == round(DURATION * 50) * (len(bodies) - 1)
    seen = set()
    for i, r in enumerate(np.searchsorted(run["time_ns"], t)):
        assert run["time_ns"][r] == t[i]
        (name,) = child[i]
        assert parent[i] == ["world"] and name in bodies[1:]
        b = bodies.index(name)
        w, x, y, z = run["poses"]["body_xquat"][r, b]
        assert np.allclose(quat[i], [[x, y, z, w]], atol=1e-6)  # float32 there
        assert np.allclose(trans[i], [run["poses"]["body_xpos"][r, b]], atol=1e-6)
        seen.add((int(t[i]), name))
    assert len(seen) == len(t)
