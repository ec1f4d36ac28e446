"""run.mcap as docs/logs.md describes it, read back with the plain ``mcap`` library.

The reading side of most tests uses only ``mcap`` and a local JSON decoder (no
project code), so that they check what a user's own tools see; the loader
tests then check ``hydrocascade.logs.load_run`` against the same data.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import synthetic_run as synth  # tests/synthetic_run.py (pytest puts tests/ on sys.path)
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

CONTRACT = synth.CONTRACT
SCALARS = {"lyapunov_V", "lyapunov_V_mechanical", "lyapunov_V_observer", "lyapunov_V_force",
           "lyapunov_V_mechanical_scaled", "lyapunov_V_observer_scaled",
           "lyapunov_V_force_scaled", "lyapunov_V_rate", "stability_alpha", "stability_D_bar",
           "stability_rho_norm", "stability_residual_bound"}
META_KEYS = {"version", "mujoco_version", "joint_names", "cylinder_names", "config_toml",
             "scenario", "created_utc"}


class JsonDecoderFactory(DecoderFactory):
    """The few lines a user writes to decode json channels with plain mcap."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data)


def _write(path: Path, blocks, info, status="ok", reason=None, **kw):
    from hydrocascade.recorders.mcap_log import McapRecorder

    rec = McapRecorder(path, **kw)
    rec.open(info)
    for b in blocks:
        rec.write(b)
    rec.close(status, reason)
    return rec


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=2.0, block_s=0.05)
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    _write(path, blocks, info)
    time_ns, topics = synth.concat(blocks)
    return {"path": path, "info": info, "blocks": blocks, "time_ns": time_ns, "topics": topics}


def _bitwise_equal(a, b) -> bool:
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


# -- the file as plain mcap sees it -----------------------------------------------------

def test_channels_schemas_and_fields(run):
    from hydrocascade.recorders.base import TOPICS

    with open(run["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, "no summary section"
    by_topic = {ch.topic: ch for ch in summary.channels.values()}
    assert set(CONTRACT) <= set(by_topic), f"missing channels: {set(CONTRACT) - set(by_topic)}"
    info = run["info"]
    for topic, fields in CONTRACT.items():
        ch = by_topic[topic]
        assert ch.message_encoding == "json"
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        assert doc["type"] == "object"
        props = doc["properties"]
        assert list(props) == fields, f"{topic}: schema fields {list(props)}"
        for name in fields:
            p = props[name]
            assert p["description"].startswith(TOPICS[topic][name]), (topic, name)
            assert p["description"].split(";")[0].strip(), "unit first in the description"
            if name in SCALARS:
                assert p["type"] == "number"
            else:
                assert p["type"] == "array" and p["items"] == {"type": "number"}
                n = len(info.joint_names) if name in {"q", "qdot", "q_desired", "qdot_desired",
                                                      "qddot_desired", "q_error", "qdot_error",
                                                      "s0", "measured_q", "measured_qdot"} \
                    else len(info.cylinder_names)
                assert p["minItems"] == p["maxItems"] == n, (topic, name)


def test_one_message_per_channel_per_row_with_the_written_values(run):
    time_ns, topics = run["time_ns"], run["topics"]
    got: dict[str, list] = {t: [] for t in CONTRACT}
    times: dict[str, list] = {t: [] for t in CONTRACT}
    with open(run["path"], "rb") as f:
        reader = make_reader(f, decoder_factories=[JsonDecoderFactory()])
        # the state channels only: the /scene channels are protobuf (tests/test_foxglove_scene.py)
        for _s, channel, message, decoded in reader.iter_decoded_messages(
                topics=list(CONTRACT), log_time_order=False):
            assert message.log_time == message.publish_time
            got[channel.topic].append(decoded)
            times[channel.topic].append(message.log_time)
    for topic, fields in CONTRACT.items():
        t = np.array(times[topic], dtype=np.int64)
        assert len(t) == len(time_ns), f"{topic}: {len(t)} messages for {len(time_ns)} rows"
        assert np.all(np.diff(t) > 0), f"{topic}: log times not strictly increasing"
        assert np.array_equal(t, time_ns), "log time = simulation time in ns"
        for name in fields:
            values = np.array([m[name] for m in got[topic]], dtype=np.float64)
            assert _bitwise_equal(values, topics[topic][name]), (topic, name)
        assert all(set(m) == set(fields) for m in got[topic])


def test_metadata_attachment_and_status(run):
    info = run["info"]
    with open(run["path"], "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    assert "hydrocascade" in meta and "hydrocascade.status" in meta
    m = meta["hydrocascade"]
    assert META_KEYS <= set(m)
    assert json.loads(m["joint_names"]) == info.joint_names
    assert json.loads(m["cylinder_names"]) == info.cylinder_names
    assert m["config_toml"] == info.config_toml
    assert m["scenario"] == info.scenario
    assert m["version"] == info.version and m["mujoco_version"] == info.mujoco_version
    assert m["created_utc"] == info.created_utc
    assert meta["hydrocascade.status"]["status"] == "ok"
    assert "reason" not in meta["hydrocascade.status"]
    (model,) = [a for a in attachments if a.name == "model.xml"]
    assert model.media_type == "application/xml"
    assert model.data.decode() == info.model_xml


def test_status_is_the_last_record_before_the_summary(run):
    with open(run["path"], "rb") as f:
        records = list(StreamReader(f).records)
    kinds = [type(r).__name__ for r in records]
    data_end = kinds.index("DataEnd")
    last_data = [r for r in records[:data_end] if type(r).__name__ in ("Chunk", "Metadata",
                                                                       "Message", "Attachment")]
    assert type(last_data[-1]).__name__ == "Metadata"
    assert last_data[-1].name == "hydrocascade.status"


def test_chunks_zstd_and_at_most_a_tenth_of_a_second(run):
    with open(run["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = summary.chunk_indexes
    assert len(chunks) >= 19  # 2 s in chunks of <= 0.1 s
    assert {c.compression for c in chunks} == {"zstd"}
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    # a chunk spans < 0.1 s of samples, however long the blocks it was written from
    assert max(spans) < 0.1 + 1e-9, max(spans)
    assert all(c.compressed_size < c.uncompressed_size for c in chunks)
    stats = summary.statistics
    by_topic = {ch.topic: ch.id for ch in summary.channels.values()}
    for topic in CONTRACT:
        assert stats.channel_message_counts[by_topic[topic]] == len(run["time_ns"]), topic
    assert stats.message_count == sum(stats.channel_message_counts.values())


def test_non_finite_values_survive_as_nan(tmp_path):
    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.2)
    blocks[1].topics["/cylinder/state"]["p_a"][3, 1] = np.nan
    blocks[1].topics["/controller/state"]["lyapunov_V"][4] = np.inf
    path = tmp_path / "run.mcap"
    _write(path, blocks, info, status="diverged", reason="pressure NaN")
    from hydrocascade.logs import load_run

    log = load_run(path)
    k = len(blocks[0])
    assert np.isnan(log.topics["/cylinder/state"]["p_a"][k + 3, 1])
    assert np.isnan(log.topics["/controller/state"]["lyapunov_V"][k + 4])  # JSON null
    assert np.isfinite(log.topics["/cylinder/state"]["p_a"][k + 3, 0])


def _plain_messages(blocks):
    """The state messages as the plainest encoder writes them: orjson of a dict per row
    ({field: [values]} or {field: value}), in channel order, with the row index."""
    import orjson

    from hydrocascade.recorders.base import TOPICS

    out = {t: [] for t in TOPICS}
    row = 0
    for b in blocks:
        for i in range(len(b)):
            for topic, fields in TOPICS.items():
                msg = {}
                for name in fields:
                    v = b.topics[topic][name][i]
                    msg[name] = float(v) if np.ndim(v) == 0 else [float(x) for x in v]
                out[topic].append((row, int(b.time_ns[i]), orjson.dumps(msg)))
            row += 1
    return out


@pytest.mark.parametrize("block_s, chunk_size", [(0.05, None), (0.1, None), (0.037, None),
                                                 (0.05, 20_000)],
                         ids=["blocks-50ms", "blocks-100ms", "blocks-37ms", "small-chunks"])
def test_messages_are_those_of_the_plain_encoder(tmp_path, block_s, chunk_size):
    """Byte for byte, record by record in file order: each state message is orjson of its
    row's dict (non-finite values as null), with the row index as sequence number; the
    bulk encoder and its chunking change none of it."""
    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.6, block_s=block_s)
    blocks[1].topics["/cylinder/state"]["p_a"][3, 1] = np.nan
    blocks[2].topics["/arm/state"]["q"][1, 0] = -np.inf
    blocks[2].topics["/controller/state"]["lyapunov_V"][0] = np.inf
    blocks[3].topics["/cylinder/state"]["z"][2, 0] = -0.0
    path = tmp_path / "run.mcap"
    _write(path, blocks, info, chunk_size=chunk_size)
    want = _plain_messages(blocks)
    got = {t: [] for t in want}
    with open(path, "rb") as f:
        channels = {}
        for r in StreamReader(f).records:
            kind = type(r).__name__
            if kind == "Channel":
                channels[r.id] = r.topic
            elif kind == "Message" and channels[r.channel_id] in got:
                assert r.log_time == r.publish_time
                got[channels[r.channel_id]].append((r.sequence, r.log_time, r.data))
    for topic in want:
        assert len(got[topic]) == len(want[topic]), topic
        for g, w in zip(got[topic], want[topic], strict=True):
            assert g == w, (topic, g[0], g[2][:120], w[2][:120])


def test_a_block_with_its_rows_writes_the_same_file(tmp_path):
    """The simulation's blocks carry their values as one row array (``LogBlock.rows``),
    which the recorder encodes in one piece; the file is byte for byte the one written
    from the fields alone."""
    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.6, block_s=0.037)
    blocks[1].topics["/cylinder/state"]["p_a"][3, 1] = np.nan
    blocks[2].topics["/cylinder/state"]["z"][2, 0] = -0.0
    _write(tmp_path / "fields.mcap", blocks, info)
    rows = synth.with_rows(info, blocks)
    assert all(b.rows is not None for b in rows)
    _write(tmp_path / "rows.mcap", rows, info)
    assert (tmp_path / "rows.mcap").read_bytes() == (tmp_path / "fields.mcap").read_bytes()


def test_the_simulation_hands_its_rows_over_with_the_fields_as_their_views():
    """What the recorders may rely on: every field of a simulation's block is the view of
    ``block.rows`` that ``block.layout`` gives, and a copy keeps it so."""
    from hydrocascade.config import load_config
    from hydrocascade.recorders.base import row_layout
    from hydrocascade.sim import Simulation

    seen = []

    class Check:
        def open(self, info):
            pass

        def write(self, block):
            for b in (block, block.copy()):
                assert b.rows is not None and b.rows.flags.c_contiguous
                assert b.rows.shape[0] == len(b)
                for topic, name, c, width in b.layout:
                    arr = b.topics[topic][name]
                    want = b.rows[:, c] if width is None else b.rows[:, c:c + width]
                    assert np.shares_memory(arr, b.rows) and arr.shape == want.shape
                    assert np.array_equal(arr, want, equal_nan=True)
            seen.append(block.copy())

        def close(self, *a):
            pass

    sim = Simulation(load_config(None, ["simulation.duration=0.25"]))
    sim.run([Check()], block_size=100)
    assert len(seen) == 3
    info = sim.run_info()
    assert seen[0].layout == row_layout(info.fields, len(info.joint_names),
                                        len(info.cylinder_names))
    assert {t: set(f) for t, f in seen[0].topics.items()} == \
        {t: set(f) for t, f in info.fields.topics.items()}


def test_chunks_are_closed_as_soon_as_the_next_row_could_not_join(tmp_path):
    """A chunk whose 0.1 s are full is written at the end of the block that filled it (not
    when the next row arrives), so a hard kill then loses nothing of it; the chunks are
    those a lazy close would make."""
    from hydrocascade.logs import load_run
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.5, block_s=0.1)
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    rec.open(info)
    for i, b in enumerate(blocks):
        rec.write(b)
        rows = len(load_run(path))  # the file as a reader sees it now (no summary yet)
        assert rows == 100 * (i + 1), f"after block {i}: {rows} rows on disk"
    rec.close("ok")
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert [(c.message_start_time, c.message_end_time) for c in chunks] == [
        (i * 100_000_000, i * 100_000_000 + 99_000_000) for i in range(5)]


# -- the loader -------------------------------------------------------------------------

def test_loader_returns_the_written_arrays_bitwise(run):
    from hydrocascade.logs import load_run

    log = load_run(run["path"])
    info = run["info"]
    assert log.complete and log.status == "ok" and log.reason is None
    assert log.joint_names == info.joint_names and log.cylinder_names == info.cylinder_names
    assert log.metadata["joint_names"] == info.joint_names  # lists decoded
    assert log.metadata["config_toml"] == info.config_toml
    assert log.model_xml == info.model_xml
    assert np.array_equal(log.time_ns, run["time_ns"])
    assert log.time.dtype == np.float64
    assert np.array_equal(log.time, run["time_ns"] / 1e9)
    for topic, fields in CONTRACT.items():
        assert list(log.topics[topic]) == fields
        for name in fields:
            want = run["topics"][topic][name]
            arr = log.topics[topic][name]
            assert arr.shape == want.shape, (topic, name, arr.shape)
            assert _bitwise_equal(arr, want), (topic, name)


def test_loader_reads_a_subset_of_topics(run):
    from hydrocascade.logs import load_run

    log = load_run(run["path"], topics=["/arm/state"])
    assert list(log.topics) == ["/arm/state"]
    assert np.array_equal(log.time_ns, run["time_ns"])
    assert _bitwise_equal(log.topics["/arm/state"]["q"], run["topics"]["/arm/state"]["q"])


def test_loader_dataframe(run):
    from hydrocascade.logs import load_run

    log = load_run(run["path"])
    cols = log.column_names("/arm/state")
    assert "q[shoulder]" in cols and "q_error[elbow]" in cols
    assert "lyapunov_V" in log.column_names("/controller/state")
    assert "p_a[cylinder2]" in log.column_names("/cylinder/state")
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pandas"):
            log.to_dataframe("/arm/state")
        return
    df = log.to_dataframe("/cylinder/state")
    assert len(df) == len(log) and "p_a[cylinder1]" in df.columns
    assert np.array_equal(df["p_a[cylinder1]"].to_numpy(),
                          log.topics["/cylinder/state"]["p_a"][:, 0])


def test_loader_dataframe_without_pandas(run, monkeypatch):
    from hydrocascade.logs import load_run

    log = load_run(run["path"])
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas -> ImportError
    with pytest.raises(ImportError, match="needs pandas"):
        log.to_dataframe("/arm/state")


def test_loader_missing_file(tmp_path):
    from hydrocascade.logs import load_run

    with pytest.raises(FileNotFoundError, match="nothere.mcap"):
        load_run(tmp_path / "nothere.mcap")


@pytest.mark.parametrize("fraction", [0.23, 0.5, 0.81, 0.999])
def test_truncated_file_recovers_every_complete_chunk(run, tmp_path, fraction):
    """A writer killed hard leaves no summary and a cut record: every complete chunk survives."""
    from hydrocascade.logs import load_run

    data = run["path"].read_bytes()
    with open(run["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    # cut inside the data section (before the status record and the summary)
    last_chunk = max(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = int(fraction * (last_chunk.chunk_start_offset + last_chunk.chunk_length))
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(data[:cut])
    complete_chunks = [c for c in summary.chunk_indexes
                       if c.chunk_start_offset + c.chunk_length <= cut]
    # the plain library's summary reader fails on it, as it would after SIGKILL
    with open(cut_path, "rb") as f, pytest.raises(Exception):  # noqa: B017
        make_reader(f).get_summary()
    log = load_run(cut_path)
    assert not log.complete and log.status is None
    assert log.joint_names == run["info"].joint_names
    assert log.model_xml == run["info"].model_xml
    # chunks hold whole rows of all three channels
    expected_end = max((c.message_end_time for c in complete_chunks), default=-1)
    n_rows = int(np.searchsorted(run["time_ns"], expected_end, side="right"))
    assert len(log) == n_rows, (len(log), n_rows)
    assert np.array_equal(log.time_ns, run["time_ns"][:n_rows])
    for topic, fields in CONTRACT.items():
        for name in fields:
            assert _bitwise_equal(log.topics[topic][name], run["topics"][topic][name][:n_rows])
    # what is lost is at most the chunk in progress: < 0.1 s before the cut
    if n_rows < len(run["time_ns"]):
        next_chunk = min((c for c in summary.chunk_indexes if c not in complete_chunks),
                         key=lambda c: c.chunk_start_offset)
        assert next_chunk.message_end_time - next_chunk.message_start_time < 1e8


def test_sigkill_loses_at_most_a_tenth_of_a_second(tmp_path):
    """A real hard kill of a writing process, not a simulated cut."""
    path = tmp_path / "run.mcap"
    tests_dir = Path(__file__).resolve().parent
    script = textwrap.dedent(f"""
        import importlib.util, os, signal, sys
        spec = importlib.util.spec_from_file_location("s", {str(tests_dir / 'synthetic_run.py')!r})
        s = importlib.util.module_from_spec(spec); spec.loader.exec_module(s)
        from hydrocascade.recorders.mcap_log import McapRecorder
        info = s.make_info()
        blocks = s.make_blocks(info, duration=1.5, block_s=0.05)
        rec = McapRecorder({str(path)!r})
        rec.open(info)
        for b in blocks:
            rec.write(b)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tests_dir.parent) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", script], env=env, timeout=120,
                          capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    from hydrocascade.logs import load_run

    log = load_run(path)
    assert not log.complete
    assert log.time[-1] >= 1.5 - 0.001 - 0.1, f"lost more than 0.1 s: ends at {log.time[-1]}"
    assert np.all(np.diff(log.time_ns) == 1_000_000)


# -- closing -----------------------------------------------------------------------------

def test_close_on_an_error_path_writes_diverged_with_reason(tmp_path):
    from hydrocascade.logs import load_run
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.5)
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    reason = "p_a of cylinder1 left [0, 21 MPa] at t = 0.3 s"
    try:
        rec.open(info)
        for i, b in enumerate(blocks):
            if i == 6:
                raise FloatingPointError(reason)
            rec.write(b)
    except FloatingPointError as exc:
        rec.close("diverged", str(exc))
    finally:
        rec.close("ok")  # the loop's generic cleanup: must not overwrite or break the file
    with open(path, "rb") as f:
        meta = [(m.name, m.metadata) for m in make_reader(f).iter_metadata()]
    status = [md for name, md in meta if name == "hydrocascade.status"]
    assert status == [{"status": "diverged", "reason": reason, "samples": str(6 * 50)}]
    log = load_run(path)
    assert log.complete and log.status == "diverged" and log.reason == reason
    assert len(log) == 300


def test_interrupted_and_close_without_open(tmp_path):
    from hydrocascade.logs import load_run
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    path = tmp_path / "run.mcap"
    _write(path, synth.make_blocks(info, duration=0.1), info, status="interrupted",
           reason="SIGINT")
    log = load_run(path)
    assert (log.status, log.reason, len(log)) == ("interrupted", "SIGINT", 100)
    McapRecorder(tmp_path / "never.mcap").close("ok")  # never opened: nothing, no error
    assert not (tmp_path / "never.mcap").exists()


def test_write_memory_does_not_grow_with_run_length(tmp_path):
    from hydrocascade.recorders.mcap_log import McapRecorder

    info = synth.make_info()
    blocks = synth.make_blocks(info, duration=0.5)
    peaks = []
    for repeats in (2, 8):  # 1 s and 4 s of samples
        rec = McapRecorder(tmp_path / f"run{repeats}.mcap")
        rec.open(info)
        tracemalloc.start()
        offset = 0
        for _ in range(repeats):
            for b in blocks:
                shifted = synth.LogBlock(time_ns=b.time_ns + offset, topics=b.topics, poses=b.poses)
                rec.write(shifted)
            offset += 500_000_000
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        rec.close("ok")
    # 3 s more samples (about 1.9 MB of JSON): the peak stays that of one chunk or so
    assert peaks[1] - peaks[0] < 300_000, peaks


def test_no_stray_files(tmp_path):
    # the recorder writes exactly one file
    d = tmp_path / "only"
    d.mkdir()
    info = synth.make_info()
    _write(d / "run.mcap", synth.make_blocks(info, duration=0.1), info)
    assert sorted(p.name for p in d.iterdir()) == ["run.mcap"]


@pytest.mark.parametrize("layout", ["chunked", "unindexed", "uncompressed", "unchunked"])
def test_loader_reads_files_of_another_writer_as_plain_mcap_does(tmp_path, layout):
    """A log written by the plain mcap writer (chunk sizes, compression and indexes other than
    the project's; a topic and a protobuf channel left out of the arrays) gives what mcap's
    own reader decodes, message by message."""
    from mcap.writer import CompressionType, IndexType, Writer

    from hydrocascade.logs import load_run

    path = tmp_path / "other.mcap"
    rng = np.random.default_rng(7)
    rows = [{"q": [float(a), float(b)], "p": float(c)} for a, b, c in rng.normal(size=(500, 3))]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2000, use_chunking=layout != "unchunked",
                   compression=(CompressionType.NONE if layout == "uncompressed"
                                else CompressionType.ZSTD),
                   index_types=IndexType.NONE if layout == "unindexed" else IndexType.ALL)
        w.start()
        schema = w.register_schema("state", "jsonschema", json.dumps(
            {"type": "object", "properties": {"q": {"type": "array", "maxItems": 2},
                                              "p": {"type": "number"}}}).encode())
        a = w.register_channel("/a", "json", schema)
        b = w.register_channel("/b", "json", schema)
        pb = w.register_channel("/scene", "protobuf", w.register_schema("x", "protobuf", b""))
        for k, row in enumerate(rows):
            t = 1000 * k
            w.add_message(a, t, json.dumps(row).encode(), t)
            w.add_message(pb, t, b"\x00\x01", t)
            w.add_message(b, t, json.dumps({"q": row["q"][::-1], "p": -row["p"]}).encode(), t)
        w.finish()
    with open(path, "rb") as f:
        plain = {}
        for _s, ch, msg, doc in make_reader(f, decoder_factories=[JsonDecoderFactory()]
                                            ).iter_decoded_messages(topics=["/a", "/b"]):
            plain.setdefault(ch.topic, []).append((msg.log_time, doc))
    log = load_run(path)
    assert sorted(log.topics) == ["/a", "/b"] and log.other_topics == {"/scene": "x"}
    for topic, got in plain.items():
        assert np.array_equal(log.time_ns, [t for t, _ in got])
        assert np.array_equal(log.topics[topic]["q"], [d["q"] for _, d in got])
        assert np.array_equal(log.topics[topic]["p"], [d["p"] for _, d in got])
    assert list(load_run(path, topics=["/b"]).topics) == ["/b"]


def test_a_chunk_that_cannot_be_read_adds_nothing(run):
    """A chunk cut inside a record, behind a valid CRC, raises and leaves what was read
    before it as it was (the reader keeps every complete chunk of a cut file and none of
    a broken one)."""
    import zlib

    from mcap.records import Chunk

    from hydrocascade.logs import _Collected, _read_records

    whole = _read_records(run["path"], None)
    ch = next(c for c in whole.channels.values() if c.topic == "/arm/state")
    records = bytearray()  # a whole message record, then one whose payload is cut
    payload = b'{"q": [0.1, 0.2]}'
    head = ch.id.to_bytes(2, "little") + (0).to_bytes(4, "little") + (5).to_bytes(8, "little") * 2
    records += bytes([0x05]) + (len(head) + len(payload)).to_bytes(8, "little") + head + payload
    records += bytes([0x05]) + (len(head) + 40).to_bytes(8, "little") + head + payload
    chunk = Chunk(compression="", data=bytes(records), message_end_time=5, message_start_time=5,
                  uncompressed_crc=zlib.crc32(records), uncompressed_size=len(records))
    out = _Collected()
    out.add_channel(ch)
    out.messages[ch.id][0].append(1)
    out.messages[ch.id][1].append(b"{}")
    with pytest.raises(ValueError, match="cut short"):
        out.add_chunk(chunk)
    assert out.messages[ch.id] == ([1], [b"{}"])
    # the same records whole: both messages read
    good = bytes(records[:len(records) - (9 + len(head) + len(payload))]) * 2
    out.add_chunk(Chunk(compression="", data=good, message_end_time=5, message_start_time=5,
                        uncompressed_crc=zlib.crc32(good), uncompressed_size=len(good)))
    assert out.messages[ch.id] == ([1, 5, 5], [b"{}", payload, payload])
