"""MCAP run log (``run.mcap``) as specified in ``shared/spec/contract.md``.

Layout of the file:

* one channel per contract topic (``/arm/state``, ``/cylinder/state``,
  ``/controller/state``), message encoding ``json``, schema encoding
  ``jsonschema``; each schema lists every field with its description (unit
  first) from :data:`hydrocascade.recorders.base.TOPICS`;
* one message per channel per log row; ``log_time == publish_time ==`` the
  simulation time in ns from the start of the run; ``sequence`` is the row index;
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
channels. Completed chunks are handed to the operating system at once, so a
process killed hard (SIGKILL) loses only the chunk in progress, at most 0.1 s
of the run; :func:`hydrocascade.logs.load_run` recovers every complete chunk
of such a file.

Memory: the writer keeps only the chunk in progress and one small index
record per chunk (for the summary), so memory does not grow with the
number of samples beyond about 100 bytes per 0.1 s.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import BinaryIO

import orjson
from mcap.writer import CompressionType, Writer

from .base import JOINT_FIELDS, SCALAR_FIELDS, TOPICS, LogBlock, RunInfo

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


def _field_kind(name: str) -> str:
    if name in SCALAR_FIELDS:
        return "scalar"
    return "joint" if name in JOINT_FIELDS else "cylinder"


def topic_schema(topic: str, n_joints: int | None = None, n_cylinders: int | None = None) -> dict:
    """The JSON schema (as a dict) of one contract topic.

    Array fields are ``{"type": "array", "items": {"type": "number"}}`` (with
    ``minItems``/``maxItems`` when the sizes are given), scalar fields
    ``{"type": "number"}``; every field carries its description from ``TOPICS``.
    """
    props: dict[str, dict] = {}
    for name, desc in TOPICS[topic].items():
        kind = _field_kind(name)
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
        "required": list(TOPICS[topic]),
    }


def estimate_row_bytes(n_joints: int, n_cylinders: int) -> int:
    """Uncompressed chunk bytes of one log row (all three messages)."""
    total = 0
    for fields in TOPICS.values():
        total += _MESSAGE_RECORD_OVERHEAD + 2  # braces
        for name in fields:
            kind = _field_kind(name)
            n = 1 if kind == "scalar" else (n_joints if kind == "joint" else n_cylinders)
            total += len(name) + 4 + 2 * (kind != "scalar") + _BYTES_PER_FLOAT * max(n, 1)
    return total


class McapRecorder:
    """Writes ``run.mcap``; implements :class:`hydrocascade.recorders.base.Recorder`.

    ``chunk_size``: uncompressed bytes after which a chunk is closed and
    compressed, whatever time it spans; ``None`` (default): 1.25 times the
    estimated bytes of :data:`CHUNK_SECONDS` of rows at the run's log rate
    (193 kB on the rig at 1 kHz). Independently of it a chunk never spans more
    than :data:`CHUNK_SECONDS` of simulated time.
    """

    def __init__(self, path: str | Path, chunk_size: int | None = None) -> None:
        self.path = Path(path)
        self.chunk_size = chunk_size
        self._stream: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._fields: dict[str, list[str]] = {}
        self._rows = 0
        self._last_time_ns: int | None = None
        self._chunk_t0: int | None = None  # time of the first row of the chunk in progress
        self._chunk_span_ns = round(CHUNK_SECONDS * 1e9)
        self._closed = False

    # -- Recorder ---------------------------------------------------------------
    def open(self, info: RunInfo) -> None:
        if self._writer is not None or self._closed:
            raise RuntimeError(f"McapRecorder({self.path}) is already open or closed")
        nj, nc = len(info.joint_names), len(info.cylinder_names)
        if self.chunk_size is None:
            rows = max(1, math.floor(CHUNK_SECONDS * float(info.log_rate_hz)))
            self.chunk_size = max(4096, int(1.25 * rows * estimate_row_bytes(nj, nc)))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        try:
            w = Writer(self._stream, chunk_size=int(self.chunk_size),
                       compression=CompressionType.ZSTD)
            w.start(profile="", library=f"hydrocascade/{info.version}")
            for topic in TOPICS:
                schema = topic_schema(topic, nj, nc)
                sid = w.register_schema(name=SCHEMA_NAMES[topic], encoding="jsonschema",
                                        data=orjson.dumps(schema, option=orjson.OPT_INDENT_2))
                self._channels[topic] = w.register_channel(topic=topic, message_encoding="json",
                                                           schema_id=sid)
                self._fields[topic] = list(TOPICS[topic])
            w.add_metadata("hydrocascade", {
                "version": str(info.version),
                "mujoco_version": str(info.mujoco_version),
                "joint_names": orjson.dumps(list(info.joint_names)).decode(),
                "cylinder_names": orjson.dumps(list(info.cylinder_names)).decode(),
                "config_toml": info.config_toml,
                "scenario": info.scenario,
                "created_utc": info.created_utc,
                "log_rate_hz": repr(float(info.log_rate_hz)),
            })
            w.add_attachment(create_time=0, log_time=0, name="model.xml",
                             media_type="application/xml", data=info.model_xml.encode("utf-8"))
            self._stream.flush()
        except BaseException:
            self._stream.close()
            self._stream = None
            raise
        self._writer = w

    def write(self, block: LogBlock) -> None:
        w = self._writer
        if w is None:
            raise RuntimeError(f"McapRecorder({self.path}) is not open")
        k = len(block)
        if k == 0:
            return
        times = [int(t) for t in block.time_ns.tolist()]
        if self._last_time_ns is not None and times[0] <= self._last_time_ns:
            raise ValueError(f"block starts at {times[0]} ns, not after the last logged "
                             f"sample at {self._last_time_ns} ns")
        # columns as Python lists once per block: orjson then serialises plain floats
        columns: dict[str, list[tuple[str, list]]] = {}
        for topic, fields in self._fields.items():
            data = block.topics.get(topic)
            if data is None:
                raise KeyError(f"LogBlock has no topic {topic!r}")
            cols = []
            for name in fields:
                if name not in data:
                    raise KeyError(f"LogBlock topic {topic!r} has no field {name!r}")
                arr = data[name]
                if arr.shape[0] != k:
                    raise ValueError(f"{topic} {name}: {arr.shape[0]} rows, time_ns has {k}")
                cols.append((name, arr.tolist()))
            columns[topic] = cols
        add = w.add_message
        dumps = orjson.dumps
        seq0 = self._rows
        chans = [(self._channels[tp], columns[tp]) for tp in self._fields]
        span = self._chunk_span_ns
        t0 = times[0] if self._chunk_t0 is None else self._chunk_t0
        for i in range(k):
            t = times[i]
            if t - t0 >= span:
                w.flush()  # close the chunk on a row boundary and hand it to the OS
                t0 = t
            for cid, cols in chans:
                add(cid, t, dumps({name: col[i] for name, col in cols}, option=_ORJSON_OPTS),
                    t, seq0 + i)
        self._chunk_t0 = t0
        self._rows += k
        self._last_time_ns = times[-1]
        # hand the completed chunks to the OS (not the chunk in progress)
        self._stream.flush()

    def close(self, status: str, reason: str | None = None) -> None:
        """Writes the status record and the summary. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        w, stream = self._writer, self._stream
        self._writer = None
        self._stream = None
        if w is None:
            if stream is not None:
                stream.close()
            return
        try:
            w.flush()  # close the chunk in progress so the status is the last data record
            record = {"status": str(status), "samples": str(self._rows)}
            if status != "ok":
                record["reason"] = "" if reason is None else str(reason)
            w.add_metadata("hydrocascade.status", record)
            w.finish()
        finally:
            stream.close()

    @property
    def rows_written(self) -> int:
        return self._rows
