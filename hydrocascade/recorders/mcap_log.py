"""MCAP run log (``run.mcap``), as docs/logs.md describes it for users.

Layout of the file:

* one channel per state topic (``/arm/state``, ``/cylinder/state``,
  ``/controller/state``), message encoding ``json``, schema encoding
  ``jsonschema``; each schema lists every field with its description (unit
  first) from the run's field table (``RunInfo.fields``, :mod:`hydrocascade.logfields`);
* one message per channel per log row; ``log_time == publish_time ==`` the
  simulation time in ns from the start of the run; ``sequence`` is the row index;
* the arm for Foxglove's 3D panel (:mod:`hydrocascade.recorders.foxglove_scene`):
  ``/scene/transforms`` (``foxglove.FrameTransforms``) and ``/scene/cylinders``
  (``foxglove.SceneUpdate``) at ``scene_rate_hz`` (50 Hz, the rows at the start of
  each 20 ms), ``/scene/links`` (``foxglove.SceneUpdate``) once with the first row;
  protobuf-encoded with the schemas of the ``foxglove-sdk`` package. Each of these
  messages follows the three state messages of its row in the chunk, so every chunk
  stays in log-time order;
* metadata record ``hydrocascade`` (``version``, ``mujoco_version``,
  ``joint_names`` and ``cylinder_names`` as JSON lists, ``config_toml``,
  ``scenario``, ``created_utc``, plus ``log_rate_hz``), attachment ``model.xml``
  (``application/xml``), and on close a metadata record ``hydrocascade.status``
  (``status``, ``reason`` unless "ok", ``samples``), then the summary section;
* zstd-compressed chunks.

JSON has no NaN or infinity: orjson writes non-finite floats as ``null``
(:func:`hydrocascade.logs.load_run` reads them back as NaN).

Chunking: a chunk is closed every :data:`CHUNK_SECONDS` (0.1 s) of simulated
time, on a log-row boundary, and in any case once its uncompressed content
exceeds ``chunk_size`` bytes (a memory bound). Measured on the rig (2 joints, 2
cylinders, full-precision values): the three messages of a row are about 404
(``/arm/state``), 506 (``/cylinder/state``) and 430 (``/controller/state``)
bytes of JSON, 1.43 kB per row with the 31-byte message record headers, about
143 kB uncompressed (about 55 kB zstd) per simulated 0.1 s at 1 kHz. The
default ``chunk_size=None`` sets the byte limit to 1.25 times the estimated
size of 0.1 s of rows at ``info.log_rate_hz`` (:func:`estimate_row_bytes`, 1.55
kB per row on the rig, so 193 kB at 1 kHz), so the 0.1 s time limit is what
normally closes a chunk and every chunk holds whole rows of all three
channels. Completed chunks are handed to the operating system at once, so of
the rows it was given, a process killed hard (SIGKILL) loses only the chunk in
progress, at most 0.1 s (a run hands its rows on in blocks of 1 s: docs/logs.md);
:func:`hydrocascade.logs.load_run` recovers every complete chunk of such a file.

Memory: the writer keeps only the chunk in progress and one small index
record per chunk (for the summary), so memory does not grow with the
number of samples beyond about 100 bytes per 0.1 s.

A chunk is closed at the end of the block that filled it (when the next row, one
row period on, could not join it), not when the next row arrives: what a block
completed is on disk when ``write`` returns, and the chunks are the same.

Speed (docs/performance.md): a block is encoded in bulk, never one Python call per
message. One orjson call writes the block's rows (``LogBlock.rows``, the simulation's row
array as it is, or assembled from the fields: shortest round-trip floats, ``null`` for
non-finite), and a compiled kernel (:func:`_encode_rows`) walks that text once, row by
row, laying out the message records of every row (record header, then the JSON text
from a per-topic template with the row's values in order), followed by the row's scene
records (all of a block's scene messages come from one compiled call,
:meth:`~hydrocascade.recorders.foxglove_scene.FoxgloveScene.samples`), so the messages
are byte for byte those ``orjson.dumps({field: value, ...})`` writes
(``tests/test_mcap_log.py`` compares them). The message indexes and the summary are
written with the ``mcap`` library's record classes; chunks are compressed with zstd at
level 1 (about twice the speed of the default level 3 for 15 % larger chunks; the
negative levels gain little more speed for 60 % larger chunks) with a 128 kB window and a
4 kB hash table (:data:`ZSTD_PARAMS`: on the paper's run 10 % less time than level 1's
defaults for a chunk's size, and 4 % smaller chunks; any zstd decoder reads them).
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import defaultdict
from pathlib import Path
from typing import BinaryIO

import numpy as np
import orjson
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from .._jit import jit
from .base import DEFAULT_TABLE, FieldTable, LogBlock, RunInfo, row_layout
from .foxglove_scene import (
    CYLINDERS_TOPIC,
    LINKS_TOPIC,
    SCENE_SCHEMAS,
    TRANSFORMS_TOPIC,
    FoxgloveScene,
    scene_schema,
)
from .geometry import GEOMETRY_RATE_HZ

__all__ = ["McapRecorder", "SCHEMA_NAMES", "topic_schema", "estimate_row_bytes",
           "CHUNK_SECONDS"]

#: the longest stretch of simulated time one chunk holds (the loss on a hard kill)
CHUNK_SECONDS = 0.1

SCHEMA_NAMES = {
    "/arm/state": "hydrocascade.ArmState",
    "/cylinder/state": "hydrocascade.CylinderState",
    "/controller/state": "hydrocascade.ControllerState",
}

_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY

# JSON bytes of one float64 as orjson writes it for full-precision values
# (shortest round-trip form, e.g. "-0.0012345678901234567" or "8123456.789012345",
# plus the separator): measured mean 19.5 on the synthetic rig data, 21 keeps margin.
_BYTES_PER_FLOAT = 21
# opcode + length + channel id + sequence + log time + publish time
_MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


def topic_schema(topic: str, n_joints: int | None = None, n_cylinders: int | None = None,
                 table: FieldTable = DEFAULT_TABLE) -> dict:
    """The JSON schema (as a dict) of one contract topic of a run's field ``table``.

    Array fields are ``{"type": "array", "items": {"type": "number"}}`` (with
    ``minItems``/``maxItems`` when the sizes are given), scalar fields
    ``{"type": "number"}``; every field carries its description from ``table.topics``.
    """
    props: dict[str, dict] = {}
    for name, desc in table.topics[topic].items():
        kind = table.field_kind(name)
        if kind == "scalar":
            props[name] = {"type": "number", "description": desc}
            continue
        n = n_joints if kind == "joint" else n_cylinders
        over = "joints (metadata joint_names)" if kind == "joint" else \
            "cylinders (metadata cylinder_names)"
        entry: dict = {"type": "array", "items": {"type": "number"},
                       "description": f"{desc} [indexed by {over}, model order]"}
        if n is not None:
            entry["minItems"] = n
            entry["maxItems"] = n
        props[name] = entry
    return {
        "title": SCHEMA_NAMES.get(topic, topic),
        "description": (f"hydrocascade {topic}, one message per log sample; log_time = "
                        "simulation time in ns from the start of the run. SI units "
                        "(unit first in each description). Non-finite values are written "
                        "as null (JSON has no NaN)."),
        "type": "object",
        "properties": props,
        "required": list(table.topics[topic]),
    }


def estimate_row_bytes(n_joints: int, n_cylinders: int,
                       table: FieldTable = DEFAULT_TABLE) -> int:
    """Uncompressed chunk bytes of one log row (all three messages)."""
    total = 0
    for fields in table.topics.values():
        total += _MESSAGE_RECORD_OVERHEAD + 2  # braces
        for name in fields:
            kind = table.field_kind(name)
            n = 1 if kind == "scalar" else (n_joints if kind == "joint" else n_cylinders)
            total += len(name) + 4 + 2 * (kind != "scalar") + _BYTES_PER_FLOAT * max(n, 1)
    return total


ZSTD_LEVEL = 1
#: zstd level 1 with a 128 kB window and a 4 kB hash table (level 1's defaults for a chunk
#: of 100-200 kB are 256 kB and 16 kB): 10 % faster on the log's chunks, and 4 % smaller
ZSTD_PARAMS = dict(window_log=17, hash_log=12, min_match=7)
#: opcode + record length + channel id + sequence + log time + publish time
_MSG_HEADER = 1 + 8 + 2 + 4 + 8 + 8
_INDEX_HEADER = struct.Struct("<BQHI")  # MessageIndex: opcode, length, channel, bytes
_I64 = np.zeros(0, dtype=np.int64)
_U8 = np.zeros(0, dtype=np.uint8)
_SPANS = np.zeros((0, 0, 2), dtype=np.int64)
_NO_SCENE = (_U8, _I64, _I64, _I64, _U8, _SPANS)


def _c64(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (itself when it is one)."""
    return np.ascontiguousarray(a, dtype=np.float64)


@jit
def _put_header(out, pos, length, ch, seq, tns):
    """A Message record's header (opcode, record length, channel, sequence, log and publish
    time) at out[pos]; returns where its data starts."""
    out[pos] = 0x05  # Message opcode
    for b in range(8):
        out[pos + 1 + b] = (length >> (8 * b)) & 0xFF
    out[pos + 9] = ch & 0xFF
    out[pos + 10] = (ch >> 8) & 0xFF
    for b in range(4):
        out[pos + 11 + b] = (seq >> (8 * b)) & 0xFF
    for b in range(8):
        out[pos + 15 + b] = (tns >> (8 * b)) & 0xFF
        out[pos + 23 + b] = (tns >> (8 * b)) & 0xFF
    return pos + 31


@jit
def _put_record(out, pos, ch, seq, tns, data, a, b):
    """A Message record with data[a:b] at out[pos]; returns where it ends."""
    pos = _put_header(out, pos, 22 + b - a, ch, seq, tns)
    for j in range(b - a):
        out[pos + j] = data[a + j]
    return pos + b - a


@jit
def _encode_rows(src, slot_pre, pre, topic_slots, topic_suffix, chan, seq0, time_ns, out,
                 rec_off, row_end, lk_data, lk_chan, lk_seq, lk_off, sc_rows, sc_chan, sc_seq,
                 sc_data, sc_span, sc_off):
    """Message records of every row into ``out``: the state topics, then the scene records
    of the row; returns the bytes used.

    src: the orjson text of the block's rows, ``[[v0,v1,...],[...],...]``, whose values
    are the message slots in order; slot_pre[s] = (offset, length) in ``pre``: the
    template text before slot s; topic t has slots topic_slots[t]..topic_slots[t+1] and
    closes with topic_suffix[t] = (offset, length) in ``pre``; chan[t] its channel id.
    Scene: lk_data (empty: none) is one message on channel lk_chan, sequence lk_seq, after
    the first row's state records (its offset into lk_off[0]); sampled row sc_rows[j]
    (ascending) is followed by one record per kind kk: channel sc_chan[kk], sequence
    sc_seq[kk] + j, data sc_data[sc_span[j, kk, 0]:sc_span[j, kk, 1]], its offset into
    sc_off[j, kk]. Out: rec_off[i, t] where the record of row i, topic t starts; row_end[i]
    where row i's records end.
    """
    pos = 0
    ntop = chan.shape[0]
    nk = sc_chan.shape[0]
    j = 0  # src[j]: the character before the row's '[' (the outer '[' or a ',')
    xj = 0
    nsc = sc_rows.shape[0]
    for i in range(time_ns.shape[0]):
        j += 2
        tns = time_ns[i]
        seq = seq0 + i
        for t in range(ntop):
            start = pos
            rec_off[i, t] = start
            pos += 31  # the header, written once the length is known
            for s in range(topic_slots[t], topic_slots[t + 1]):
                o = slot_pre[s, 0]
                for b in range(slot_pre[s, 1]):
                    out[pos + b] = pre[o + b]
                pos += slot_pre[s, 1]
                ch = src[j]  # the value, up to the ',' or ']' after it
                while ch != 44 and ch != 93:
                    out[pos] = ch
                    pos += 1
                    j += 1
                    ch = src[j]
                j += 1
            o = topic_suffix[t, 0]
            for b in range(topic_suffix[t, 1]):
                out[pos + b] = pre[o + b]
            pos += topic_suffix[t, 1]
            _put_header(out, start, pos - start - 9, chan[t], seq, tns)
        if i == 0 and lk_data.shape[0] > 0:
            lk_off[0] = pos
            pos = _put_record(out, pos, lk_chan, lk_seq, tns, lk_data, 0, lk_data.shape[0])
        if xj < nsc and sc_rows[xj] == i:
            for kk in range(nk):
                sc_off[xj, kk] = pos
                pos = _put_record(out, pos, sc_chan[kk], sc_seq[kk] + xj, tns, sc_data,
                                  sc_span[xj, kk, 0], sc_span[xj, kk, 1])
            xj += 1
        row_end[i] = pos
    return pos


@jit
def _sample_rows(time_ns, period, have_last, last_bucket, idx):
    """:func:`hydrocascade.recorders.geometry.sample_rows` compiled (period > 0, in ns;
    ``have_last`` False: no earlier bucket): the rows into ``idx``; returns (their count,
    the new last bucket)."""
    n = 0
    prev = 0
    new_last = last_bucket
    for i in range(time_ns.shape[0]):
        bucket = time_ns[i] // period
        if (i == 0 or bucket != prev) and (not have_last or bucket > last_bucket):
            idx[n] = i
            n += 1
            new_last = bucket
        prev = bucket
    return n, new_last


@jit
def _chunk_breaks(time_ns, row_end, t0, have, used, span, limit, breaks):
    """Rows before which a new chunk starts; returns their count (written into ``breaks``).

    A chunk never spans ``span`` ns or more of log time and, once it holds a row, takes
    another only while it stays within ``limit`` bytes. t0: first log time of the chunk in
    progress (``have`` rows so far, ``used`` bytes); row_end[i]: end offset of row i.
    """
    n = 0
    prev = 0
    for i in range(time_ns.shape[0]):
        size = row_end[i] - prev
        if have > 0 and (time_ns[i] - t0 >= span or used + size > limit):
            breaks[n] = i
            n += 1
            have = 0
            used = 0
        if have == 0:
            t0 = time_ns[i]
        have += 1
        used += size
        prev = row_end[i]
    return n


class _Plan:
    """What :func:`_encode_rows` needs for a run's topics and sizes: the message templates,
    whose value slots are the columns of the run's log rows
    (:func:`~hydrocascade.recorders.base.row_layout`) in order."""

    def __init__(self, channels: dict[str, int], n_joints: int, n_cylinders: int,
                 table: FieldTable = DEFAULT_TABLE):
        self.layout = row_layout(table, n_joints, n_cylinders)
        self.ncol = table.layout(n_joints, n_cylinders)[0]
        first = {(topic, name): c for topic, name, c, _w in self.layout}
        pre = bytearray()
        slot_col, slot_pre, topic_slots, suffix = [], [], [0], []
        for topic, fields in table.topics.items():
            text = b"{"
            for f_i, name in enumerate(fields):
                kind = table.field_kind(name)
                text += (b"," if f_i else b"") + orjson.dumps(name) + b":"
                if kind == "scalar":
                    els = [0]
                else:
                    els = list(range(n_joints if kind == "joint" else n_cylinders))
                    text += b"["
                for e_i, el in enumerate(els):
                    if e_i:
                        text += b","
                    slot_pre.append((len(pre), len(text)))
                    pre += text
                    text = b""
                    slot_col.append(first[topic, name] + el)
                if kind != "scalar":
                    text += b"]"
            text += b"}"
            suffix.append((len(pre), len(text)))
            pre += text
            topic_slots.append(len(slot_col))
        if slot_col != list(range(self.ncol)):  # FieldTable.fields are in topic order
            raise ValueError("the log row's columns are not in the order of the messages' "
                             "fields (FieldTable.fields must be in topic order)")
        self.slot_pre = np.array(slot_pre, dtype=np.int64).reshape(-1, 2)
        self.pre = np.frombuffer(bytes(pre), dtype=np.uint8)
        self.topic_slots = np.array(topic_slots, dtype=np.int64)
        self.topic_suffix = np.array(suffix, dtype=np.int64).reshape(-1, 2)
        self.chan = np.array([channels[t] for t in table.topics], dtype=np.int64)
        self.template_bytes = len(pre) + _MSG_HEADER * len(table.topics)


class McapRecorder:
    """Writes ``run.mcap``; implements :class:`hydrocascade.recorders.base.Recorder`.

    ``chunk_size``: uncompressed bytes after which a chunk is closed and
    compressed, whatever time it spans; ``None`` (default): 1.25 times the
    estimated bytes of :data:`CHUNK_SECONDS` of rows at the run's log rate
    (193 kB on the rig at 1 kHz). Independently of it a chunk never spans more
    than :data:`CHUNK_SECONDS` of simulated time. Chunks always hold whole rows.

    ``scene``: write the Foxglove 3D channels (``/scene/...``); ``scene_rate_hz``: their
    rate (``None``: every row). Measured on the rig (the paper's 24 s run, 1 kHz rows,
    50 Hz scene; docs/logs.md): a scene sample is 113 bytes of transforms and 494 bytes of
    cylinder update, the file grows 5.6 % (6.70 to 7.07 MB: floats compress poorly) and
    writing it takes about 1 ms more CPU per simulated second (its compiled protobuf
    writers, :mod:`hydrocascade.recorders.foxglove_scene`).
    """

    def __init__(self, path: str | Path, chunk_size: int | None = None, scene: bool = True,
                 scene_rate_hz: float | None = GEOMETRY_RATE_HZ) -> None:
        self.path = Path(path)
        self.chunk_size = chunk_size
        self.scene = scene
        self.scene_rate_hz = scene_rate_hz
        self._scene: FoxgloveScene | None = None
        self._scene_cids: dict[str, int] = {}  # topic -> channel id
        self._scene_seq: dict[int, int] = {}  # channel id -> next sequence number
        self._scene_bucket: int | None = None
        self._links_written = False
        # the chunk in progress: (log time, offset) of each scene message, per channel
        self._pend_scene: dict[int, list[np.ndarray]] = {}  # (n, 2) arrays
        self._stream: BinaryIO | None = None
        self._pos = 0  # bytes written to the file
        self._plan: _Plan | None = None
        self._channels: dict[str, int] = {}
        self._fields: dict[str, list[str]] = {}
        self._schemas: list[Schema] = []
        self._channel_records: list[Channel] = []
        self._rows = 0
        self._last_time_ns: int | None = None
        self._chunk_span_ns = round(CHUNK_SECONDS * 1e9)
        self._row_ns = 1  # the log period (ns), from the run's log rate
        self._zstd = zstandard.ZstdCompressor(
            compression_params=zstandard.ZstdCompressionParameters.from_level(
                ZSTD_LEVEL, **ZSTD_PARAMS))
        self._out = np.empty(0, dtype=np.uint8)  # the encoded records of the last block
        self._idx = np.empty(0, dtype=np.int64)  # the scene's sampled rows of a block
        # the chunk in progress: record bytes, and per row its time and record offsets
        self._pend: list[bytes] = []
        self._pend_bytes = 0
        self._pend_times: list[np.ndarray] = []
        self._pend_offsets: list[np.ndarray] = []  # (rows, topics), from the chunk's start
        self._pend_t0 = 0
        self._pend_rows = 0
        # for the summary
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._stats = Statistics(attachment_count=0, channel_count=0,
                                 channel_message_counts=defaultdict(int), chunk_count=0,
                                 message_count=0, metadata_count=0, message_start_time=0,
                                 message_end_time=0, schema_count=0)
        self._closed = False

    # -- low-level writing ------------------------------------------------------
    def _put(self, data: bytes) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def _record(self, record) -> int:
        """Writes one record outside chunks; returns its length in bytes."""
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        self._put(data)
        return len(data)

    def _metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        n = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=n, name=name))
        self._stats.metadata_count += 1

    # -- Recorder ---------------------------------------------------------------
    def open(self, info: RunInfo) -> None:
        if self._stream is not None or self._closed:
            raise RuntimeError(f"McapRecorder({self.path}) is already open or closed")
        nj, nc = len(info.joint_names), len(info.cylinder_names)
        table = info.fields
        if self.chunk_size is None:
            rows = max(1, math.floor(CHUNK_SECONDS * float(info.log_rate_hz)))
            self.chunk_size = max(4096, int(1.25 * rows * estimate_row_bytes(nj, nc, table)))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._put(MCAP0_MAGIC)
            self._record(Header(profile="", library=f"hydrocascade/{info.version}"))
            for i, topic in enumerate(table.topics, start=1):
                schema = Schema(id=i, name=SCHEMA_NAMES[topic], encoding="jsonschema",
                                data=orjson.dumps(topic_schema(topic, nj, nc, table),
                                                  option=orjson.OPT_INDENT_2))
                channel = Channel(id=i, schema_id=i, topic=topic, message_encoding="json",
                                  metadata={})
                self._record(schema)
                self._record(channel)
                self._schemas.append(schema)
                self._channel_records.append(channel)
                self._channels[topic] = i
                self._fields[topic] = list(table.topics[topic])
            if self.scene:
                ntop = len(table.topics)
                self._open_scene(info, schema_id=ntop + 1, channel_id=ntop + 1)
            self._stats.schema_count = len(self._schemas)
            self._stats.channel_count = len(self._channel_records)
            self._metadata("hydrocascade", {
                "version": str(info.version),
                "mujoco_version": str(info.mujoco_version),
                "joint_names": orjson.dumps(list(info.joint_names)).decode(),
                "cylinder_names": orjson.dumps(list(info.cylinder_names)).decode(),
                "config_toml": info.config_toml,
                "scenario": info.scenario,
                "created_utc": info.created_utc,
                "log_rate_hz": repr(float(info.log_rate_hz)),
            })
            xml = info.model_xml.encode("utf-8")
            offset = self._pos
            n = self._record(Attachment(create_time=0, log_time=0, name="model.xml",
                                        media_type="application/xml", data=xml))
            self._attachment_indexes.append(AttachmentIndex(
                offset=offset, length=n, create_time=0, log_time=0, data_size=len(xml),
                name="model.xml", media_type="application/xml"))
            self._stats.attachment_count += 1
            self._stream.flush()
        except BaseException:
            self._stream.close()
            self._stream = None
            raise
        self._plan = _Plan(self._channels, nj, nc, table)
        self._row_ns = max(1, round(1e9 / float(info.log_rate_hz)))

    def _open_scene(self, info: RunInfo, schema_id: int, channel_id: int) -> None:
        """Schemas and channels of the Foxglove 3D scene (Foxglove's own protobuf schemas)."""
        import mujoco

        self._scene = FoxgloveScene(mujoco.MjModel.from_xml_string(info.model_xml), info)
        schema_ids: dict[str, int] = {}
        for topic, name in SCENE_SCHEMAS.items():
            if name not in schema_ids:
                sname, encoding, data = scene_schema(name)
                schema = Schema(id=schema_id, name=sname, encoding=encoding, data=data)
                self._record(schema)
                self._schemas.append(schema)
                schema_ids[name] = schema_id
                schema_id += 1
            channel = Channel(id=channel_id, schema_id=schema_ids[name], topic=topic,
                              message_encoding="protobuf", metadata={})
            self._record(channel)
            self._channel_records.append(channel)
            self._scene_cids[topic] = channel_id
            self._scene_seq[channel_id] = 0
            channel_id += 1

    def _scene_records(self, block: LogBlock, time_ns: np.ndarray):
        """The scene's messages of a block, as :func:`_encode_rows` takes them: the links
        (once, with the first row; else empty) and, at the sampled rows, the transforms
        and the cylinders (rows, channels, first sequences, data, spans)."""
        scene = self._scene
        k = time_ns.shape[0]
        if self._idx.shape[0] < k:
            self._idx = np.empty(k, dtype=np.int64)
        if self.scene_rate_hz:
            period = max(1, round(1e9 / self.scene_rate_hz))
            have = self._scene_bucket is not None
            m, last = _sample_rows(time_ns, period, have,
                                   self._scene_bucket if have else 0, self._idx)
            if m:
                self._scene_bucket = int(last)
            idx = self._idx[:m]
        else:
            idx = np.arange(k, dtype=np.int64)
        links = _U8
        if not self._links_written:  # once, after the state messages of the first row
            links = np.frombuffer(scene.links(int(time_ns[0])), dtype=np.uint8)
            self._links_written = True
            self._count(self._scene_cids[LINKS_TOPIC], 1)
        poses = block.poses or {}
        xpos, xquat = poses.get("body_xpos"), poses.get("body_xquat")
        sites = poses.get("site_xpos")
        do_tf = xpos is not None and xquat is not None
        do_cyl = sites is not None and bool(scene.cylinders)
        kinds = [cid for cid, on in ((self._scene_cids[TRANSFORMS_TOPIC], do_tf),
                                     (self._scene_cids[CYLINDERS_TOPIC], do_cyl)) if on]
        if not idx.size or not kinds:
            return links, idx[:0], _I64, _I64, _U8, _SPANS
        data, spans = scene.samples(
            time_ns, idx, _c64(xpos) if do_tf else None, _c64(xquat) if do_tf else None,
            _c64(sites) if do_cyl else None)
        seq = np.array([self._scene_seq[cid] for cid in kinds], dtype=np.int64)
        for cid in kinds:
            self._count(cid, idx.shape[0])
        return links, idx, np.array(kinds, dtype=np.int64), seq, data, spans

    def _count(self, cid: int, n: int) -> None:
        """n more messages on scene channel cid."""
        self._scene_seq[cid] += n
        self._stats.channel_message_counts[cid] += n
        self._stats.message_count += n

    def _rows_of(self, block: LogBlock, k: int) -> np.ndarray:
        """The block's values as one C-contiguous (k, columns) array in the plan's row
        layout: the block's own rows when it has them in that layout, else assembled from
        its fields (validating the block)."""
        plan = self._plan
        rows = block.rows
        if rows is not None and (block.layout is plan.layout or block.layout == plan.layout):
            if rows.shape != (k, plan.ncol):
                raise ValueError(f"LogBlock rows: shape {rows.shape}, expected "
                                 f"({k}, {plan.ncol})")
            return _c64(rows)
        topics = block.topics
        for topic, fields in self._fields.items():
            data = topics.get(topic)
            if data is None:
                raise KeyError(f"LogBlock has no topic {topic!r}")
            for name in fields:
                if name not in data:
                    raise KeyError(f"LogBlock topic {topic!r} has no field {name!r}")
                if data[name].shape[0] != k:
                    raise ValueError(f"{topic} {name}: {data[name].shape[0]} rows, "
                                     f"time_ns has {k}")
        rows = np.empty((k, plan.ncol))
        for topic, name, c, width in plan.layout:
            if width is None:
                rows[:, c] = topics[topic][name]
            else:
                rows[:, c:c + width] = topics[topic][name]
        return rows

    def write(self, block: LogBlock) -> None:
        if self._stream is None or self._plan is None:
            raise RuntimeError(f"McapRecorder({self.path}) is not open")
        k = len(block)
        if k == 0:
            return
        time_ns = np.array(block.time_ns, dtype=np.int64)  # a copy: blocks are reused
        if self._last_time_ns is not None and int(time_ns[0]) <= self._last_time_ns:
            raise ValueError(f"block starts at {int(time_ns[0])} ns, not after the last logged "
                             f"sample at {self._last_time_ns} ns")
        plan = self._plan
        # every value of the block in one orjson call: "[[row 0],[row 1],...]"; the values
        # of a row follow its '[' (numbers and null contain no ',' or ']')
        src = np.frombuffer(orjson.dumps(self._rows_of(block, k), option=_ORJSON_OPTS),
                            dtype=np.uint8)
        if self._scene is not None:
            links, sc_rows, sc_chan, sc_seq, sc_data, sc_span = self._scene_records(block,
                                                                                    time_ns)
        else:
            links, sc_rows, sc_chan, sc_seq, sc_data, sc_span = _NO_SCENE
        n_sc = sc_rows.shape[0] * sc_chan.shape[0]
        need = src.shape[0] + k * plan.template_bytes + links.shape[0] + \
            int(sc_span[-1, -1, 1] if n_sc else 0) + _MSG_HEADER * (n_sc + 1)
        if self._out.shape[0] < need:  # one buffer for all blocks (no fresh pages per block)
            self._out = np.empty(max(need, 2 * self._out.shape[0]), dtype=np.uint8)
        out = self._out
        ntop = len(self._fields)
        rec_off = np.empty((k, ntop), dtype=np.int64)
        row_end = np.empty(k, dtype=np.int64)
        lk_off = np.zeros(1, dtype=np.int64)
        sc_off = np.empty((sc_rows.shape[0], sc_chan.shape[0]), dtype=np.int64)
        lk_chan = self._scene_cids.get(LINKS_TOPIC, 0)
        _encode_rows(src, plan.slot_pre, plan.pre, plan.topic_slots, plan.topic_suffix,
                     plan.chan, self._rows, time_ns, out, rec_off, row_end, links, lk_chan, 0,
                     lk_off, sc_rows, sc_chan, sc_seq, sc_data, sc_span, sc_off)
        breaks = np.empty(k, dtype=np.int64)
        nb = _chunk_breaks(time_ns, row_end, self._pend_t0, self._pend_rows, self._pend_bytes,
                           self._chunk_span_ns, int(self.chunk_size), breaks)
        a = 0
        for b in [*breaks[:nb].tolist(), k]:
            if b > a:
                lo = int(rec_off[a, 0])
                hi = int(row_end[b - 1])
                if self._pend_rows == 0:
                    self._pend_t0 = int(time_ns[a])
                shift = self._pend_bytes - lo
                self._pend.append(out[lo:hi])  # a view: copied if still pending at the end
                self._pend_times.append(time_ns[a:b])
                self._pend_offsets.append(rec_off[a:b] + shift)
                if a == 0 and links.shape[0]:
                    self._pend_scene.setdefault(lk_chan, []).append(
                        np.array([[time_ns[0], lk_off[0] + shift]], dtype=np.int64))
                if n_sc:
                    j0, j1 = np.searchsorted(sc_rows, (a, b))
                    if j1 > j0:
                        t = time_ns[sc_rows[j0:j1]]
                        for kk, cid in enumerate(sc_chan.tolist()):
                            self._pend_scene.setdefault(cid, []).append(
                                np.stack([t, sc_off[j0:j1, kk] + shift], axis=1))
                self._pend_bytes += hi - lo
                self._pend_rows += b - a
            if b < k:
                self._finish_chunk()
            a = b
        self._rows += k
        self._last_time_ns = int(time_ns[-1])
        self._stats.message_count += k * ntop
        for cid in plan.chan.tolist():
            self._stats.channel_message_counts[cid] += k
        if self._stats.message_start_time == 0 and self._rows == k:
            self._stats.message_start_time = int(time_ns[0])
        self._stats.message_end_time = max(self._stats.message_end_time, int(time_ns[-1]))
        # a chunk that the next row (one row period on) would close is closed now, so that
        # what is written reaches the OS at once (the same chunks either way)
        step = int(time_ns[-1] - time_ns[-2]) if k > 1 else self._row_ns
        if self._pend_rows and int(time_ns[-1]) + step - self._pend_t0 >= self._chunk_span_ns:
            self._finish_chunk()
        if self._pend:
            self._pend = [bytes(p) if isinstance(p, np.ndarray) else p for p in self._pend]
        # hand the completed chunks to the OS (not the chunk in progress)
        self._stream.flush()

    def _finish_chunk(self) -> None:
        """Compresses and writes the chunk in progress with its message indexes."""
        if self._pend_rows == 0:
            return
        data = self._pend[0] if len(self._pend) == 1 else b"".join(self._pend)
        times = np.concatenate(self._pend_times)
        offsets = np.concatenate(self._pend_offsets)
        self._pend, self._pend_times, self._pend_offsets = [], [], []
        self._pend_rows = self._pend_bytes = 0
        compressed = self._zstd.compress(data)
        t0, t1 = int(times[0]), int(times[-1])
        body = struct.pack("<QQQI", t0, t1, len(data), zlib.crc32(data)) + \
            struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", len(compressed))
        chunk_start = self._pos
        self._put(struct.pack("<BQ", Opcode.CHUNK, len(body) + len(compressed)) + body)
        self._put(compressed)
        chunk_length = self._pos - chunk_start
        # the message indexes, all in one write: the state channels (one entry per row),
        # then the scene's
        index_start = self._pos
        index_offsets = {}
        chans = self._plan.chan.tolist()
        n = times.shape[0]
        entries = np.empty((len(chans), n, 2), dtype="<u8")
        entries[:, :, 0] = times
        entries[:, :, 1] = offsets.T
        pieces = []
        pos = index_start
        for t, cid in enumerate(chans):
            payload = entries[t].tobytes()
            index_offsets[cid] = pos
            pieces += (_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 6 + len(payload), cid,
                                          len(payload)), payload)
            pos += _INDEX_HEADER.size + len(payload)
        for cid in sorted(self._pend_scene):
            parts = self._pend_scene[cid]
            payload = (parts[0] if len(parts) == 1 else np.concatenate(parts)).astype(
                "<u8").tobytes()
            index_offsets[cid] = pos
            pieces += (_INDEX_HEADER.pack(Opcode.MESSAGE_INDEX, 6 + len(payload), cid,
                                          len(payload)), payload)
            pos += _INDEX_HEADER.size + len(payload)
        self._put(b"".join(pieces))
        self._pend_scene = {}
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=index_offsets,
            message_index_length=self._pos - index_start, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(data)))
        self._stats.chunk_count += 1

    def close(self, status: str, reason: str | None = None) -> None:
        """Writes the status record and the summary. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        stream = self._stream
        if stream is None:
            return
        try:
            self._finish_chunk()  # the status is the last data record
            record = {"status": str(status), "samples": str(self._rows)}
            if status != "ok":
                record["reason"] = "" if reason is None else str(reason)
            self._metadata("hydrocascade.status", record)
            self._finish()
        finally:
            self._stream = None
            stream.close()

    def _finish(self) -> None:
        """DataEnd, the summary section (as ``mcap.writer.Writer.finish``), footer, magic."""
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channel_records),
                  (Opcode.STATISTICS, [self._stats]),
                  (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                  (Opcode.METADATA_INDEX, self._metadata_indexes)]
        for opcode, records in groups:
            start = rb.count
            for r in records:
                r.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=rb.count - start))
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     summary_offset_start), crc)
        self._put(summary)
        self._record(Footer(summary_start=summary_start,
                            summary_offset_start=summary_offset_start, summary_crc=crc))
        self._put(MCAP0_MAGIC)

    @property
    def rows_written(self) -> int:
        return self._rows
