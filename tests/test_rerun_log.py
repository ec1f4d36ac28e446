"""run.rrd as docs/logs.md describes it, read back with rerun's own reader."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import synthetic_run as synth  # tests/synthetic_run.py (pytest puts tests/ on sys.path)
from rerun.chunk import RrdReader

JOINT_FIELDS = {"q", "qdot", "q_desired", "qdot_desired", "qddot_desired", "q_error",
                "qdot_error", "s0", "measured_q", "measured_qdot"}
CONTRACT = synth.CONTRACT
DURATION = 2.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from hydrocascade.recorders.rerun_log import RerunRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=DURATION, block_s=0.05)
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    rec = RerunRecorder(path)
    rec.open(info)
    for b in blocks:
        rec.write(b)
    rec.close("diverged", "synthetic divergence for the test")
    rec.close("ok")  # idempotent
    reader = RrdReader(path)
    chunks = reader.stream().to_chunks()
    by_entity: dict[str, list] = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, []).append(c)
    time_ns, topics = synth.concat(blocks)
    poses = {k: np.concatenate([b.poses[k] for b in blocks]) for k in blocks[0].poses}
    return {"path": path, "info": info, "reader": reader, "chunks": chunks,
            "by_entity": by_entity, "time_ns": time_ns, "topics": topics, "poses": poses}


def _temporal(run, entity):
    """(sim_time ns, record batches) of the temporal chunks of an entity, time-sorted."""
    times, batches = [], []
    for c in run["by_entity"].get(entity, []):
        if c.is_static:
            continue
        rb = c.to_record_batch()
        batches.append(rb)
        times.append(rb.column("sim_time").cast(pa.int64()).to_numpy())
    if not times:
        return np.empty(0, dtype=np.int64), []
    return np.concatenate(times), batches


def _component(batches, name):
    out = []
    for rb in batches:
        idx = rb.schema.get_field_index(name)
        assert idx >= 0, f"no column {name} in {rb.schema.names}"
        out.extend(rb.column(idx).to_pylist())
    return out


def _static_columns(run, entity):
    cols = {}
    for c in run["by_entity"].get(entity, []):
        if c.is_static:
            rb = c.to_record_batch()
            for name in rb.schema.names:
                cols[name] = rb.column(name).to_pylist()
    return cols


def test_application_and_sim_time_timeline(run):
    (store,) = run["reader"].recordings()
    assert store.application_id == "hydrocascade"
    durations = []
    for c in run["chunks"]:
        if "sim_time" in c.timeline_names:
            rb = c.to_record_batch()
            durations.append(rb.schema.field("sim_time").type)
    assert durations, "no sim_time timeline"
    assert all(pa.types.is_duration(t) for t in durations), set(map(str, durations))


def test_a_series_per_field_element_at_full_rate(run):
    info = run["info"]
    missing = []
    for topic, fields in CONTRACT.items():
        for name in fields:
            if name.startswith(("lyapunov_V", "stability_")):
                elements = [(None, None)]
            else:
                names = info.joint_names if name in JOINT_FIELDS else info.cylinder_names
                elements = list(enumerate(names))
            for j, el in elements:
                entity = f"{topic}/{name}" + ("" if el is None else f"/{el}")
                t, batches = _temporal(run, entity)
                if not batches:
                    missing.append(entity)
                    continue
                assert np.array_equal(np.sort(t), run["time_ns"]), entity
                values = np.array([v[0] for v in _component(batches, "Scalars:scalars")])
                want = run["topics"][topic][name]
                want = want if j is None else want[:, j]
                assert np.array_equal(values[np.argsort(t, kind="stable")], want), entity
                styles = _static_columns(run, entity)
                assert "SeriesLines:names" in styles, entity
                assert styles["SeriesLines:names"][0][0] == (name if el is None else
                                                             f"{name}[{el}]")
    assert not missing, f"missing series: {missing}"
    # a sample entity path as documented
    assert "/arm/state/q/shoulder" in run["by_entity"]
    assert "/cylinder/state/p_a/cylinder1" in run["by_entity"]
    assert "/controller/state/lyapunov_V" in run["by_entity"]


def test_geometry_from_the_mjcf(run):
    ents = run["by_entity"]
    # static link capsules in the link frames; rerun capsules start at their origin
    links = (("link1", "link1", 0.30, 0.03), ("link2", "link2", 0.25, 0.025))
    for body, geom, half, radius in links:
        cols = _static_columns(run, f"/world/{body}/{geom}")
        assert cols, f"no geometry entity /world/{body}/{geom}"
        assert np.isclose(cols["Capsules3D:lengths"][0][0], 2 * half)
        assert np.isclose(cols["Capsules3D:radii"][0][0], radius)
        assert np.allclose(cols["Capsules3D:translations"][0][0], (0.0, 0.0, -half))
        assert "Transform3D:translation" in cols and "Transform3D:quaternion" in cols
    for fixed in ("floor", "pedestal", "column"):
        assert f"/world/fixed/{fixed}" in ents, fixed
    assert "Boxes3D:half_sizes" in _static_columns(run, "/world/fixed/pedestal")
    assert "Cylinders3D:lengths" in _static_columns(run, "/world/fixed/column")
    for cyl in run["info"].cylinder_names:
        for part in ("barrel", "rod", "pivots"):
            assert f"/world/cylinders/{cyl}/{part}" in ents, (cyl, part)


def test_body_transforms_follow_the_poses_at_50_hz(run):
    info = run["info"]
    for b, body in enumerate(info.body_names):
        if b == 0:
            continue
        t, batches = _temporal(run, f"/world/{body}")
        assert len(t) == round(DURATION * 50), (body, len(t))
        rows = np.searchsorted(run["time_ns"], t)
        assert np.array_equal(run["time_ns"][rows], t)
        trans = np.array([v[0] if isinstance(v, list) else v
                          for v in _component(batches, "Transform3D:translation")], dtype=float)
        quat = np.array([v[0] if isinstance(v, list) else v
                         for v in _component(batches, "Transform3D:quaternion")], dtype=float)
        assert np.allclose(trans.reshape(-1, 3), run["poses"]["body_xpos"][rows, b])
        wxyz = run["poses"]["body_xquat"][rows, b]
        xyzw = np.concatenate([wxyz[:, 1:], wxyz[:, :1]], axis=1)
        assert np.allclose(quat.reshape(-1, 4), xyzw), "rerun quaternions are xyzw"


def test_cylinders_drawn_between_their_pivots(run):
    info = run["info"]
    site = {n: i for i, n in enumerate(info.site_names)}
    for cyl, (base, eye) in zip(info.cylinder_names, info.cylinder_sites, strict=True):
        t, batches = _temporal(run, f"/world/cylinders/{cyl}/pivots")
        assert len(t) == round(DURATION * 50)
        rows = np.searchsorted(run["time_ns"], t)
        pts = np.array(_component(batches, "Points3D:positions"), dtype=float)  # (n, 2, 3)
        assert np.allclose(pts[:, 0], run["poses"]["site_xpos"][rows, site[base]])
        assert np.allclose(pts[:, 1], run["poses"]["site_xpos"][rows, site[eye]])
        tb, barrel = _temporal(run, f"/world/cylinders/{cyl}/barrel")
        tr, rod = _temporal(run, f"/world/cylinders/{cyl}/rod")
        assert np.array_equal(tb, t) and np.array_equal(tr, t)
        start = np.array([v[0] for v in _component(barrel, "Capsules3D:translations")])
        end = np.array([v[0] for v in _component(rod, "Capsules3D:translations")])
        assert np.allclose(start, pts[:, 0]) and np.allclose(end, pts[:, 1])
        lb = np.array([v[0] for v in _component(barrel, "Capsules3D:lengths")])
        lr = np.array([v[0] for v in _component(rod, "Capsules3D:lengths")])
        pin = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1)
        assert np.all(lb > 0) and np.all(lr > 0) and np.all(lb <= pin + 1e-6)
        assert np.all(lb + lr >= pin - 1e-6), "barrel and rod together span the pins"


def test_status_is_logged(run):
    t, batches = _temporal(run, "/run/status")
    texts = [v[0] for v in _component(batches, "TextLog:text")]
    assert any("diverged" in s and "synthetic divergence" in s for s in texts), texts
    assert "TextLog:level" in batches[0].schema.names


def test_blueprint_saved_with_the_recording(run):
    (bp,) = run["reader"].blueprints()
    assert bp.application_id == "hydrocascade"
    classes, names, queries = [], [], []
    for c in run["reader"].stream(store=bp).to_chunks():
        rb = c.to_record_batch()
        for col, out in (("ViewBlueprint:class_identifier", classes),
                         ("ViewBlueprint:display_name", names), ("ViewContents:query", queries)):
            if col in rb.schema.names:
                for v in rb.column(col).to_pylist():
                    out.extend(v if isinstance(v, list) else [v])
    assert "3D" in classes and classes.count("TimeSeries") >= 4, classes
    joined = " ".join(str(q) for q in queries)
    for path in ("/arm/state/q_error", "/cylinder/state/p_a", "/controller/state/measured_p_a",
                 "/cylinder/state/f_hydraulic", "/controller/state/f_hydraulic_desired",
                 "/cylinder/state/f_friction", "/controller/state/f_friction_estimate",
                 "/cylinder/state/valve_command", "/cylinder/state/spool",
                 "/cylinder/state/opening"):
        assert path in joined, path
    assert any("Tracking error" in n for n in names), names
    # the stability monitor's tab (docs/stability.md): one view per group of its fields
    for path in ("/controller/state/lyapunov_V_force_scaled", "/controller/state/stability_alpha",
                 "/controller/state/stability_D_bar",
                 "/controller/state/stability_residual_bound"):
        assert path in joined, path
    assert any(n.startswith("alpha = lambda_min(N_2)") for n in names), names


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_a_file_that_was_not_closed_is_still_readable(tmp_path):
    """The rerun sink streams: a recording that is never closed still has its data."""
    import subprocess
    import textwrap

    path = tmp_path / "run.rrd"
    tests_dir = Path(__file__).resolve().parent
    script = textwrap.dedent(f"""
        import importlib.util, os, signal, time
        spec = importlib.util.spec_from_file_location("s", {str(tests_dir / 'synthetic_run.py')!r})
        s = importlib.util.module_from_spec(spec); spec.loader.exec_module(s)
        from hydrocascade.recorders.rerun_log import RerunRecorder
        info = s.make_info()
        rec = RerunRecorder({str(path)!r})
        rec.open(info)
        for b in s.make_blocks(info, duration=1.5):
            rec.write(b)
        rec._rec.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = str(tests_dir.parent) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", script], env=env, timeout=120, capture_output=True)
    assert proc.returncode < 0, proc.stderr.decode()[-2000:]
    chunks = RrdReader(path).stream().to_chunks()
    ents = {c.entity_path for c in chunks}
    assert "/arm/state/q/shoulder" in ents and "/world/link1/link1" in ents


def test_the_documented_reading_recipe(run):
    """docs/logs.md's recipe for one series as numpy arrays, run as written."""
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "logs.md").read_text()
    m = re.search(r"<!-- tested: rrd -->\s*```python\n(.*?)```", doc, re.S)
    assert m, "no rrd recipe in docs/logs.md"
    code = m.group(1).replace('"runs/paper/with_compensation"', repr(str(run["path"].parent)))
    ns: dict = {}
    exec(compile(code, "docs/logs.md:rrd", "exec"), ns)  # noqa: S102
    read_series = ns["read_series"]
    t_want = run["time_ns"] / 1e9
    for topic, name, j, el in (("/arm/state", "q_error", 0, "shoulder"),
                               ("/cylinder/state", "p_a", 1, "cylinder2"),
                               ("/controller/state", "lyapunov_V", None, None)):
        entity = f"{topic}/{name}" + ("" if el is None else f"/{el}")
        t, v = read_series(run["path"], entity)
        want = run["topics"][topic][name]
        assert np.array_equal(t, t_want), entity
        assert np.array_equal(v, want if j is None else want[:, j]), entity
        assert t.dtype == v.dtype == np.float64
