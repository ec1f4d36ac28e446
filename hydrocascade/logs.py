"""Reading hydrocascade run logs (``run.mcap``) for your own analysis.

Only the plain ``mcap`` library (and numpy) is needed; no simulation code runs.

Example::

    from hydrocascade.logs import load_run

    run = load_run("runs/paper-20250101T120000/run.mcap")
    print(run.status, run.complete, run.joint_names, run.cylinder_names)
    t = run.time                                   # (k,) float64 seconds
    e = run.topics["/arm/state"]["q_error"]        # (k, n_joints), rad
    p_a = run.topics["/cylinder/state"]["p_a"]     # (k, n_cylinders), Pa
    V = run.topics["/controller/state"]["lyapunov_V"]  # (k,)
    rms = (e[:, 0] ** 2).mean() ** 0.5

    df = run.to_dataframe("/cylinder/state")       # needs pandas
    df[["p_a[cylinder1]", "p_b[cylinder1]"]].plot()

A complete log (closed by its writer) is read through its summary section. A
log whose writer was killed (no summary, possibly cut mid-record) is read
sequentially and every complete chunk is recovered; ``complete`` is then False
and ``status`` None. Rows are aligned across topics: ``time`` holds the sample
times present on every topic, and every array has one row per entry of
``time``. Non-finite values (written as JSON ``null``) come back as NaN.

Only the JSON channels are decoded (the state topics). The protobuf channels for
Foxglove's 3D panel (``/scene/transforms``, ``/scene/links``, ``/scene/cylinders``) are
not read; ``RunLog.other_topics`` names them with their schemas. docs/logs.md lists
every channel and field.
"""

from __future__ import annotations

import io
import itertools
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream

__all__ = ["RunLog", "load_run", "METADATA_NAME", "STATUS_NAME"]

METADATA_NAME = "hydrocascade"
STATUS_NAME = "hydrocascade.status"
_LIST_KEYS = ("joint_names", "cylinder_names")
_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RunLog:
    """One run's MCAP log, decoded into numpy arrays.

    ``time``: float64 (k,) seconds from the start of the run; ``time_ns`` the
    same as the int64 log times. ``topics``: topic -> field -> float64 array,
    (k, n) for fields over joints or cylinders (model order, names in
    ``joint_names`` / ``cylinder_names``), (k,) for scalars. ``metadata``: the
    ``hydrocascade`` metadata record, with the JSON lists decoded.
    ``status``/``reason``: from the final ``hydrocascade.status`` record
    (``status`` None and ``complete`` False when the log was not closed).
    ``model_xml``: the MJCF from the ``model.xml`` attachment.
    """

    path: Path
    time: np.ndarray
    time_ns: np.ndarray
    topics: dict[str, dict[str, np.ndarray]]
    metadata: dict[str, Any]
    joint_names: list[str]
    cylinder_names: list[str]
    status: str | None
    reason: str | None
    complete: bool
    model_xml: str | None
    status_record: dict[str, str] = field(default_factory=dict)
    schemas: dict[str, dict] = field(default_factory=dict)  # topic -> JSON schema
    # channels that are not decoded (not JSON, e.g. the Foxglove 3D scene): topic -> schema name
    other_topics: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def column_names(self, topic: str) -> list[str]:
        """DataFrame column names of a topic: ``q[shoulder]``, ..., ``lyapunov_V``."""
        return [name for name, _ in self._columns(topic)]

    def _columns(self, topic: str) -> list[tuple[str, np.ndarray]]:
        if topic not in self.topics:
            raise KeyError(f"no topic {topic!r} in {self.path} (has {sorted(self.topics)})")
        cols: list[tuple[str, np.ndarray]] = []
        nj, nc = len(self.joint_names), len(self.cylinder_names)
        props = self.schemas.get(topic, {}).get("properties", {})
        for name, arr in self.topics[topic].items():
            if arr.ndim == 1:
                cols.append((name, arr))
                continue
            n = arr.shape[1]
            # the schema says what a field is indexed by (joints or cylinders)
            # (the default table's, for a log without schemas)
            desc = str(props.get(name, {}).get("description", ""))
            if "indexed by" in desc:
                by_joint = "indexed by joints" in desc
            else:
                from .logfields import JOINT_FIELDS

                by_joint = name in JOINT_FIELDS
            if by_joint and n == nj:
                labels = self.joint_names
            elif not by_joint and n == nc:
                labels = self.cylinder_names
            elif n == nj:
                labels = self.joint_names
            else:
                labels = [str(i) for i in range(n)]
            cols.extend((f"{name}[{label}]", arr[:, i]) for i, label in enumerate(labels))
        return cols

    def to_dataframe(self, topic: str):
        """A pandas DataFrame of one topic, indexed by ``time`` (s).

        Columns ``field[name]`` for arrays (``q[shoulder]``, ``p_a[cylinder1]``)
        and ``field`` for scalars. Raises ImportError when pandas is missing.
        """
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError(
                "RunLog.to_dataframe needs pandas, which is not installed "
                "(pip install pandas); the same data is in RunLog.topics as numpy arrays"
            ) from exc
        cols = self._columns(topic)
        return pd.DataFrame({name: arr for name, arr in cols},
                            index=pd.Index(self.time, name="time"))


def load_run(path: str | os.PathLike, topics: list[str] | None = None) -> RunLog:
    """Reads a ``run.mcap`` (complete or truncated) into a :class:`RunLog`.

    ``topics``: only these topics (default: all). Raises FileNotFoundError for
    a missing file and ValueError for a file that is not an MCAP log.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no MCAP log at {path}")
    data = _read_records(path, set(topics) if topics is not None else None)
    return _assemble(path, data, set(topics) if topics is not None else None)


# -- reading -------------------------------------------------------------------

class _Collected:
    """What a log holds, as read: its schemas, channels, the kept messages (log times and
    payloads per channel), metadata and attachments. ``wanted``: the topics to keep (None:
    every JSON topic)."""

    def __init__(self, wanted: set[str] | None = None) -> None:
        self.wanted = wanted
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: dict[int, tuple[list[int], list[bytes]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}

    def add_channel(self, ch: Channel) -> None:
        self.channels[ch.id] = ch
        if ch.message_encoding == "json" and (self.wanted is None or ch.topic in self.wanted):
            self.messages.setdefault(ch.id, ([], []))

    def add_message(self, msg: Message) -> None:
        kept = self.messages.get(msg.channel_id)  # a channel of a kept topic, seen before
        if kept is not None:
            kept[0].append(msg.log_time)
            kept[1].append(msg.data)

    def add_chunk(self, chunk: Chunk) -> None:
        """The records of ``chunk`` (decompressed and CRC checked by mcap's
        ``get_chunk_data_stream``), all or none: a chunk that cannot be read (cut short,
        corrupt) raises and adds nothing.

        mcap's ``breakup_chunk`` reads each field of each message through a stream object
        (a 24 s run's log holds about 74 000 records); here a message's fixed-size head is
        unpacked in place, a tenth of the cost, and the other records (a chunk's few
        schemas and channels) are read by mcap's own record classes."""
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(size) if size else b""
        kept = self.messages
        before = {cid: len(times) for cid, (times, _) in kept.items()}
        new_channels, new_schemas = [], []
        try:
            self._parse_chunk(data, size, new_channels, new_schemas)
        except BaseException:
            for cid in list(kept):
                if cid not in before:
                    del kept[cid]
                else:
                    del kept[cid][0][before[cid]:], kept[cid][1][before[cid]:]
            for cid in new_channels:
                self.channels.pop(cid, None)
            for sid in new_schemas:
                self.schemas.pop(sid, None)
            raise

    def _parse_chunk(self, data: bytes, size: int, new_channels: list, new_schemas: list):
        record, head, kept = _RECORD.unpack_from, _MESSAGE_HEAD.unpack_from, self.messages
        pos = 0
        while pos < size:
            if pos + _RECORD.size > size:
                raise ValueError("a chunk record cut short")
            op, length = record(data, pos)
            start = pos + _RECORD.size
            pos = start + length
            if pos > size:
                raise ValueError("a chunk record cut short")
            if op == _OP_MESSAGE:
                channel_id, _sequence, log_time, _publish_time = head(data, start)
                entry = kept.get(channel_id)
                if entry is not None:
                    entry[0].append(log_time)
                    entry[1].append(data[start + _MESSAGE_HEAD.size:pos])
            elif op == _OP_CHANNEL:
                ch = Channel.read(ReadDataStream(io.BytesIO(data[start:pos])))
                if ch.id not in self.channels:
                    new_channels.append(ch.id)
                self.add_channel(ch)
            elif op == _OP_SCHEMA:
                sc = Schema.read(ReadDataStream(io.BytesIO(data[start:pos])))
                if sc.id not in self.schemas:
                    new_schemas.append(sc.id)
                self.schemas[sc.id] = sc


#: a record's opcode and length (MCAP: uint8, uint64, little-endian); a message's head:
#: channel id, sequence, log time, publish time (uint16, uint32, uint64, uint64), its data
#: the rest of the record
_RECORD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_OP_MESSAGE, _OP_CHANNEL, _OP_SCHEMA = int(Opcode.MESSAGE), int(Opcode.CHANNEL), int(Opcode.SCHEMA)


def _check_start(path: Path, f) -> None:
    """ValueError, in a plain sentence, for a file that cannot be the start of an MCAP log."""
    head = f.read(4096)
    f.seek(0)
    if not head:
        raise ValueError(f"{path} is an empty file, not an MCAP log")
    if head[:len(_MAGIC)] == _MAGIC:
        return
    if _MAGIC.startswith(head):
        raise ValueError(f"{path} is an MCAP log cut short after {len(head)} bytes, before "
                         "its first record")
    try:
        text = b"\0" not in head and bool(head.decode("utf-8", errors="strict"))
    except UnicodeDecodeError as e:  # a multi-byte character cut at the end of the sample
        text = e.start >= len(head) - 3
    kind = "a text file" if text else "a binary file of another format"
    raise ValueError(f"{path} is not an MCAP log: it is {kind} (an MCAP log begins with the "
                     "MCAP magic bytes; a run writes one as run.mcap)")


def _read_records(path: Path, wanted: set[str] | None) -> _Collected:
    with open(path, "rb") as f:
        _check_start(path, f)
        try:
            return _read_with_summary(f, wanted)
        except Exception:  # noqa: BLE001 - any failure: no usable summary, read linearly
            f.seek(0)
            return _read_stream(f, os.path.getsize(path), wanted)


def _read_with_summary(f: io.BufferedReader, wanted: set[str] | None) -> _Collected:
    f.seek(-len(_MAGIC), io.SEEK_END)
    if f.read(len(_MAGIC)) != _MAGIC:
        raise ValueError("no closing magic: the writer did not finish the file")
    f.seek(0)
    reader = make_reader(f)
    summary = reader.get_summary()
    if summary is None:
        raise ValueError("no summary section")
    out = _Collected(wanted)
    out.schemas = dict(summary.schemas)
    for ch in summary.channels.values():
        out.add_channel(ch)
    for m in reader.iter_metadata():
        out.metadata[m.name] = dict(m.metadata)
    for a in reader.iter_attachments():
        out.attachments[a.name] = bytes(a.data)
    if not summary.chunk_indexes:
        raise ValueError("no chunk index")  # unchunked: read linearly
    kept = set(out.messages)
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if ci.message_index_offsets and kept.isdisjoint(ci.message_index_offsets):
            continue  # indexed, and none of the kept channels in it
        f.seek(ci.chunk_start_offset + _RECORD.size)
        out.add_chunk(Chunk.read(ReadDataStream(f)))
    return out


def _read_stream(f: io.BufferedReader, size: int, wanted: set[str] | None) -> _Collected:
    out = _Collected(wanted)
    reader = StreamReader(f, emit_chunks=True, record_size_limit=max(size, 1))
    records = reader.records
    try:
        first = next(records)
    except Exception as exc:  # noqa: BLE001 - the magic was there (_check_start)
        raise ValueError(f"{f.name} is an MCAP log cut short after {size} bytes, within its "
                         "header record") from exc
    del first  # the Header

    while True:
        try:
            rec = next(records)
        except StopIteration:
            break
        except Exception:  # noqa: BLE001 - cut mid-record: everything before it is kept
            break
        if isinstance(rec, Chunk):
            try:
                out.add_chunk(rec)
            except Exception:  # noqa: BLE001 - the partial last chunk
                break
        elif isinstance(rec, Message):  # unchunked files
            out.add_message(rec)
        elif isinstance(rec, Channel):
            out.add_channel(rec)
        elif isinstance(rec, Schema):
            out.schemas[rec.id] = rec
        elif isinstance(rec, Metadata):
            out.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            out.attachments[rec.name] = bytes(rec.data)
    return out


# -- assembling ------------------------------------------------------------------

def _decode_metadata(record: dict[str, str]) -> dict[str, Any]:
    meta: dict[str, Any] = dict(record)
    for key in _LIST_KEYS:
        if key in meta:
            try:
                meta[key] = orjson.loads(meta[key])
            except orjson.JSONDecodeError:
                pass
    if "log_rate_hz" in meta:
        try:
            meta["log_rate_hz"] = float(meta["log_rate_hz"])
        except ValueError:
            pass
    return meta


def _field_array(values: list, n_hint: int | None) -> np.ndarray:
    if not values:
        return np.empty((0,) if not n_hint else (0, n_hint), dtype=np.float64)
    # numbers, or lists of numbers of one length: read straight into the array, half the
    # time np.array takes over a list of lists
    n = len(values)
    try:
        if isinstance(values[0], list):
            k = len(values[0])
            if set(map(len, values)) == {k}:
                flat = itertools.chain.from_iterable(values)
                return np.fromiter(flat, dtype=np.float64, count=n * k).reshape(n, k)
        else:
            return np.fromiter(values, dtype=np.float64, count=n)
    except (TypeError, ValueError):  # a null, a ragged or mixed field: as np.array reads it
        pass
    # None (JSON null, a non-finite value) becomes NaN
    return np.array(values, dtype=np.float64)


def _assemble(path: Path, c: _Collected, wanted: set[str] | None = None) -> RunLog:
    meta = _decode_metadata(c.metadata.get(METADATA_NAME, {}))
    joint_names = list(meta.get("joint_names", []) or [])
    cylinder_names = list(meta.get("cylinder_names", []) or [])
    status_record = c.metadata.get(STATUS_NAME)
    complete = status_record is not None

    per_topic: dict[str, tuple[np.ndarray, list[dict]]] = {}
    schemas: dict[str, dict] = {}
    for cid, (times, payloads) in c.messages.items():
        ch = c.channels.get(cid)
        if ch is None:
            continue
        if ch.message_encoding != "json":
            continue
        t = np.asarray(times, dtype=np.int64)
        docs = orjson.loads(b"[" + b",".join(payloads) + b"]")  # one call for all of them
        if t.size > 1 and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t = t[order]
            docs = [docs[i] for i in order]
        per_topic[ch.topic] = (t, docs)
        schema = c.schemas.get(ch.schema_id)
        if schema is not None and schema.encoding == "jsonschema":
            try:
                schemas[ch.topic] = orjson.loads(schema.data)
            except orjson.JSONDecodeError:
                pass
    for ch in c.channels.values():  # channels without any (recovered) message
        if ch.topic not in per_topic and ch.message_encoding == "json" and (
                wanted is None or ch.topic in wanted):
            per_topic[ch.topic] = (np.empty(0, dtype=np.int64), [])
            schema = c.schemas.get(ch.schema_id)
            if schema is not None and schema.encoding == "jsonschema":
                schemas[ch.topic] = orjson.loads(schema.data)

    # align rows: the sample times present on every topic
    if per_topic:
        time_lists = [t for t, _ in per_topic.values()]
        common = time_lists[0]
        if not all(t.shape == common.shape and np.array_equal(t, common) for t in time_lists):
            for t in time_lists[1:]:
                common = np.intersect1d(common, t, assume_unique=True)
    else:
        common = np.empty(0, dtype=np.int64)

    topics: dict[str, dict[str, np.ndarray]] = {}
    for topic, (t, docs) in per_topic.items():
        if t.shape != common.shape or not np.array_equal(t, common):
            keep = np.isin(t, common)
            docs = [d for d, k in zip(docs, keep, strict=True) if k]
        props = schemas.get(topic, {}).get("properties", {})
        names = list(props)
        for d in docs[:1]:
            names += [k for k in d if k not in props]
        fields: dict[str, np.ndarray] = {}
        for name in names:
            hint = props.get(name, {}).get("maxItems")
            fields[name] = _field_array([d.get(name) for d in docs], hint)
        topics[topic] = fields

    other = {}
    for ch in c.channels.values():
        if ch.message_encoding != "json":
            schema = c.schemas.get(ch.schema_id)
            other[ch.topic] = schema.name if schema is not None else ""
    model = c.attachments.get("model.xml")
    return RunLog(
        path=path,
        time=common.astype(np.float64) / 1e9,
        time_ns=common,
        topics=topics,
        metadata=meta,
        joint_names=[str(n) for n in joint_names],
        cylinder_names=[str(n) for n in cylinder_names],
        status=status_record.get("status") if complete else None,
        reason=status_record.get("reason") if complete else None,
        complete=complete,
        model_xml=model.decode("utf-8") if model is not None else None,
        status_record=dict(status_record) if complete else {},
        schemas=schemas,
        other_topics=other,
    )
