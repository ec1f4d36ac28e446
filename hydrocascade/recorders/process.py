"""A recorder that runs in a log-writing process of its own.

:class:`ProcessRecorder` implements :class:`hydrocascade.recorders.base.Recorder`: its
``open``, ``write`` and ``close`` send the run's description, each block's arrays and the
final status through a pipe to a child process, where the real recorder (for ``"rerun"``,
:class:`hydrocascade.recorders.rerun_log.RerunRecorder`) writes the file. The file is
the one the recorder writes in this process (the same code on the same blocks); what
changes is where the work is done:

* the simulating process never imports the recorder's libraries (rerun takes 0.3-0.9 s
  to import), and the child imports them while this process sets the run up
  (:func:`prestart`; the command line forks the child from its own process, numpy
  imported, before anything else runs; otherwise it is a new interpreter);
* encoding and writing run on another core, beside the simulation (a block costs this
  process one copy of its arrays into the pipe).

``open`` and ``close`` wait for the child's answer, so an error opening or closing the
log is raised here as it would be in-process (as :class:`RecorderProcessError`, with the
child's message); ``request_open`` sends the request ahead, and the ``open`` after it
only waits for the answer (the child opens the file while this process goes on). An
error while writing is raised by the next ``write`` (or by ``close``). The child sends
nothing on its standard output but these answers (what a library prints goes to
standard error), ignores SIGINT and SIGTERM (the simulating process stops the run and
closes the log) and lives in a session of its own. If the simulating process dies, the
child sees the pipe close, closes the log as interrupted and exits. A child serves one
run at a time and then waits for the next one of the same process (so a process that
runs many logged runs imports rerun once); it exits when the process that started it
exits.
"""

from __future__ import annotations

import atexit
import os
import pickle
import queue
import select
import signal
import struct
import subprocess
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy and the recorder types are imported when a block is handled:
    import numpy as np  # prestart() runs before them, so the child starts sooner

    from .base import LogBlock, RunInfo

__all__ = ["ProcessRecorder", "RecorderProcessError", "prestart", "background_logs_default",
           "KINDS"]


def background_logs_default() -> bool:
    """Whether the logs of a run directory are written beside the simulation (run.rrd by
    a log-writing process, run.mcap on a thread,
    :func:`hydrocascade.runner.run_to_directory`): yes, unless
    ``HYDROCASCADE_BACKGROUND_LOGS=0``."""
    return os.environ.get("HYDROCASCADE_BACKGROUND_LOGS", "").strip() != "0"

#: the recorders a child can run: kind -> (module, class)
KINDS = {"rerun": ("hydrocascade.recorders.rerun_log", "RerunRecorder")}
#: the libraries of each kind: a process that has imported one does not fork its child
_LIBRARIES = {"rerun": ("rerun", "hydrocascade.recorders.rerun_log")}
#: what those libraries import on their first use, imported by the child with them, before
#: the run's first request: pyarrow's first array from numpy imports numpy.ma (10-20 ms
#: of the log's opening, which the simulating process waits for)
_FIRST_USE = {"rerun": ("numpy.ma",)}

_OPEN, _BLOCK, _CLOSE = 1, 2, 3  # requests
_OK, _ERR, _ERR_WRITE = 0, 1, 2  # answers (_ERR_WRITE: a write failed, sent at once)
_FRAME = struct.Struct("<BQ")  # request or answer: kind, payload length
# a block: rows, bodies and sites of the poses (-1: no poses)
_BLOCK_HEAD = struct.Struct("<qqq")
_POSES = ("body_xpos", "body_xquat", "site_xpos")
_PIPE_BYTES = 1 << 20  # asked for (Linux): about 10 blocks of the rig in flight
_OUTBOX = 16  # frames queued in this process before write() waits (memory stays flat)


class RecorderProcessError(RuntimeError):
    """The log-writing process reported an error (its message) or ended unexpectedly."""


def _layout(info: RunInfo) -> tuple[int, tuple]:
    """The columns of a block's rows as sent: (their number, the run's
    :func:`~hydrocascade.recorders.base.row_layout`: topic, field, first column, width or
    None for a scalar, of every field of ``info.fields``, its controller's telemetry
    included)."""
    from .base import row_layout

    nj, nc = len(info.joint_names), len(info.cylinder_names)
    return info.fields.layout(nj, nc)[0], row_layout(info.fields, nj, nc)


def _can_fork(kind: str) -> bool:
    """Whether this process may fork its log writer: Linux, the recorder's libraries not
    imported yet (the child imports them itself), and one thread in the whole process
    (native threads counted too: a lock held by another thread would stay held in the
    child)."""
    if not sys.platform.startswith("linux"):
        return False
    if any(m in sys.modules for m in _LIBRARIES.get(kind, ())):
        return False
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


class _Forked:
    """A log-writing process forked from this one, with what :class:`_Child` uses of a
    ``subprocess.Popen``: ``pid``, ``stdin``, ``stdout``, ``poll``, ``wait``, ``kill``.

    The child starts with this process's imports (numpy among them) instead of a new
    interpreter's, in a session of its own, with the two pipes as its standard input and
    output and no other descriptor of this process; it leaves with ``os._exit`` on every
    path (nothing of this process's ``atexit`` runs there).
    """

    def __init__(self, kind: str):
        to_child, from_child = os.pipe(), os.pipe()
        for f in (sys.stdout, sys.stderr):  # no buffered output written twice
            try:
                f.flush()
            except (AttributeError, OSError, ValueError):
                pass
        try:
            pid = os.fork()
        except OSError:  # no process to be had this way: the caller starts an interpreter
            for fd in (*to_child, *from_child):
                os.close(fd)
            raise
        if pid == 0:  # pragma: no cover - the child (its work is tested through the files)
            code = 1
            try:
                os.setsid()
                os.dup2(to_child[0], 0)
                os.dup2(from_child[1], 1)
                _close_inherited()
                _child_main(kind)
                code = 0
            except BaseException:  # noqa: BLE001 - said on stderr, then the exit status
                try:
                    import traceback

                    traceback.print_exc()
                except BaseException:  # noqa: BLE001
                    pass
            finally:
                os._exit(code)
        os.close(to_child[0])
        os.close(from_child[1])
        self.pid = pid
        self.returncode: int | None = None
        self.stdin = os.fdopen(to_child[1], "wb", buffering=0)
        self.stdout = os.fdopen(from_child[0], "rb", buffering=0)

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere
                self.returncode = -1
            else:
                if pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import time

        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(f"log writer {self.pid}", timeout)
            time.sleep(0.005)
        return self.returncode

    def kill(self) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _close_inherited() -> None:  # pragma: no cover - in the forked child
    """Closes every descriptor but 0, 1 and 2 (as ``subprocess`` does for a new process)."""
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        if fd > 2:
            try:
                os.close(fd)
            except OSError:  # the listing's own descriptor, already closed
                pass


# ------------------------------------------------------------------ the parent's side
class _Child:
    """One log-writing process and the two ends of its pipes."""

    def __init__(self, kind: str, fork: bool = False):
        self.kind = kind
        self.pid_owner = os.getpid()
        self.proc = None
        if fork and _can_fork(kind):
            try:
                self.proc = _Forked(kind)
            except OSError:
                pass
        if self.proc is None:
            root = str(Path(__file__).resolve().parents[2])  # where this hydrocascade lives
            env = dict(os.environ)
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"]
                                        if env.get("PYTHONPATH") else "")
            # -P: not the working directory first on sys.path, which could hold another
            # checkout's hydrocascade
            self.proc = subprocess.Popen(
                [sys.executable, "-P", "-c", "from hydrocascade.recorders.process import "
                 "_child_main; _child_main()", kind], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, start_new_session=True, env=env, bufsize=0)
        self.w = self.proc.stdin.fileno()
        self.r = self.proc.stdout.fileno()
        try:
            import fcntl

            fcntl.fcntl(self.w, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        except (ImportError, AttributeError, OSError):  # not Linux, or a smaller limit
            pass
        self.busy = False
        # frames on their way into the pipe: at most _OUTBOX of them (1.6 MB on the rig),
        # then send() waits: a log writer that falls behind slows the run down, it does not
        # fill the memory
        self.outbox: queue.Queue = queue.Queue(maxsize=_OUTBOX)
        self.sender: threading.Thread | None = None
        self.send_error: OSError | None = None

    def send(self, kind: int, parts) -> None:
        """Queues one frame for the sender thread (a copy of ``parts``)."""
        if self.send_error is not None:
            raise self.failure()
        size = sum(p.nbytes if isinstance(p, memoryview) else len(p) for p in parts)
        self.outbox.put(b"".join([_FRAME.pack(kind, size), *parts]))
        if self.sender is None:
            self.sender = threading.Thread(target=self._send_loop, daemon=True,
                                           name=f"hydrocascade-{self.kind}-log")
            self.sender.start()

    def _send_loop(self) -> None:
        """Writes the queued frames into the pipe, so that a child busy for a moment (or a
        full pipe) never holds up the simulation."""
        while True:
            frame = self.outbox.get()
            if frame is None:
                return
            data = memoryview(frame)
            try:
                while data:
                    data = data[os.write(self.w, data):]
            except OSError as e:  # the child is gone: send() and answer() report it
                self.send_error = e
                return

    def flush(self) -> None:
        """Waits until every queued frame is in the pipe (or the pipe broke)."""
        if self.sender is not None:
            self.outbox.put(None)
            self.sender.join()
            self.sender = None

    def answer(self) -> tuple[int, bytes]:
        """The child's answer to the last request (after everything queued went out)."""
        self.flush()
        if self.send_error is not None:
            raise self.failure()
        head = self._read(_FRAME.size)
        if head is None:
            raise self.failure()
        kind, n = _FRAME.unpack(head)
        body = self._read(n) if n else b""
        if body is None:
            raise self.failure()
        return kind, body

    def _read(self, n: int) -> bytes | None:
        buf = bytearray()
        while len(buf) < n:
            chunk = os.read(self.r, n - len(buf))
            if not chunk:
                return None
            buf += chunk
        return bytes(buf)

    def pending_error(self) -> RecorderProcessError | None:
        """An error the child sent while writing (without waiting), else None."""
        if os.name != "posix":
            return None
        ready, _, _ = select.select([self.r], [], [], 0)
        if not ready:
            return None
        kind, body = self.answer()
        return _error(body) if kind == _ERR_WRITE else RecorderProcessError(
            f"the {self.kind} log writer answered out of turn")

    def failure(self) -> RecorderProcessError:
        """The error to raise when the child is gone (with its own message, if it sent one)."""
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self.close_pipes()
        return RecorderProcessError(f"the {self.kind} log writer ended unexpectedly "
                                    f"(exit status {code})")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close_pipes(self) -> None:
        if self.sender is not None and self.sender.is_alive():
            try:
                self.outbox.put_nowait(None)
            except queue.Full:
                pass
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass


def _bytes(a: np.ndarray) -> memoryview:
    """The bytes of a C-contiguous array, without a copy."""
    return memoryview(a).cast("B")


def _error(body: bytes) -> RecorderProcessError:
    try:
        name, text = pickle.loads(body)
    except Exception:  # noqa: BLE001 - a garbled message is still an error
        name, text = "Error", repr(body[:200])
    return RecorderProcessError(f"{name}: {text}")


_lock = threading.Lock()
_idle: list[_Child] = []  # started, serving no run
_all: list[_Child] = []


def _acquire(kind: str) -> _Child:
    with _lock:
        pid = os.getpid()
        for c in list(_idle):
            if c.pid_owner != pid or not c.alive():  # inherited through fork, or dead
                _idle.remove(c)
                continue
            if c.kind == kind:
                _idle.remove(c)
                c.busy = True
                return c
    c = _Child(kind)
    with _lock:
        _all.append(c)
    c.busy = True
    return c


def _release(c: _Child) -> None:
    c.busy = False
    with _lock:
        if c.alive() and c.pid_owner == os.getpid():
            _idle.append(c)


def prestart(kind: str = "rerun", *, fork: bool = False) -> None:
    """Start a log-writing process for ``kind`` now (unless one is idle), so that its
    imports run while this process sets the run up.

    ``fork``: on Linux, in a process that runs one thread only, fork it from this process
    after importing numpy here, instead of starting a new interpreter: the child starts
    with numpy imported (about 0.1 s of CPU less). For a process's first moments (the
    command line calls it before anything else), not for one that has imported the
    recorder's own libraries.
    """
    with _lock:
        pid = os.getpid()
        if any(c.kind == kind and c.pid_owner == pid and c.alive() for c in _idle):
            return
    if fork:
        import numpy  # noqa: F401 - the child's share of this process's imports
    c = _Child(kind, fork=fork)
    with _lock:
        _all.append(c)
        _idle.append(c)


def release_inherited() -> None:
    """In a process forked from one that has log writers: close this copy's ends of their
    pipes, which belong to the parent, so that a writer still sees its pipe close when the
    parent exits, whatever this process goes on doing (the helper of
    :func:`hydrocascade.batch.start_beside`)."""
    pid = os.getpid()
    with _lock:
        inherited = [c for c in _all if c.pid_owner != pid]
        _all[:] = [c for c in _all if c.pid_owner == pid]
        _idle[:] = [c for c in _idle if c.pid_owner == pid]
    for c in inherited:
        c.close_pipes()


@atexit.register
def _shutdown() -> None:
    """At exit: an idle child (no log open) is stopped at once; one that still writes a
    log sees its pipe close, closes the log and exits."""
    mine = [c for c in _all if c.pid_owner == os.getpid()]
    for c in mine:
        if not c.busy:
            c.proc.kill()
        c.close_pipes()
    for c in mine:
        try:
            c.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()


class ProcessRecorder:
    """Runs the recorder ``kind`` (:data:`KINDS`) in a log-writing process.

    ``options`` go to the recorder's constructor after the path; the file is what that
    recorder writes.
    """

    def __init__(self, kind: str, path: str | Path, **options) -> None:
        if kind not in KINDS:
            raise ValueError(f"kind {kind!r}: allowed {sorted(KINDS)}")
        self.kind = kind
        self.path = Path(path)
        self.options = options
        self._child: _Child | None = None
        self._requested: tuple[_Child, RunInfo] | None = None  # open sent, not answered
        self._layout: tuple[int, tuple] = (0, ())
        self._closed = False
        self._rows = 0

    def request_open(self, info: RunInfo) -> None:
        """Sends the request to open the log and returns at once: the child opens the file
        while this process goes on; :meth:`open` then waits for its answer (and raises its
        error). ``open`` alone does both."""
        if self._child is not None or self._requested is not None or self._closed:
            raise RuntimeError(f"ProcessRecorder({self.kind}, {self.path}) is already open "
                               "or closed")
        options = dict(self.options)
        if self.kind == "rerun" and options.get("geometry") is None:
            from .geometry import scene_geometry

            options["geometry"] = scene_geometry(info)  # here: the child needs no MuJoCo
        child = _acquire(self.kind)
        try:
            child.send(_OPEN, [pickle.dumps((str(self.path), options, info))])
        except BaseException:
            self._drop(child)
            raise
        self._requested = (child, info)

    def open(self, info: RunInfo) -> None:
        """Opens the log (after :meth:`request_open`: waits for that request's answer)."""
        if self._requested is None:
            self.request_open(info)
        child, info = self._requested
        self._requested = None
        try:
            kind, body = child.answer()
        except BaseException:
            self._drop(child)
            raise
        if kind != _OK:
            _release(child)
            raise _error(body)
        self._child = child
        self._layout = _layout(info)

    def write(self, block: LogBlock) -> None:
        child = self._child
        if child is None:
            raise RuntimeError(f"ProcessRecorder({self.kind}, {self.path}) is not open")
        k = len(block)
        if k == 0:
            return
        err = child.pending_error()
        if err is not None:
            raise err
        import numpy as np

        parts = [b"", _bytes(np.ascontiguousarray(block.time_ns, dtype=np.int64)),
                 _bytes(self._rows_of(block, k))]
        poses = block.poses or {}
        nbody = nsite = -1
        if all(p in poses for p in _POSES):
            xpos, xquat, sites = (np.ascontiguousarray(poses[p], dtype=np.float64)
                                  for p in _POSES)
            nbody, nsite = xpos.shape[1], sites.shape[1]
            if (xpos.shape != (k, nbody, 3) or xquat.shape != (k, nbody, 4)
                    or sites.shape != (k, nsite, 3)):
                raise ValueError(f"LogBlock poses: shapes {xpos.shape}, {xquat.shape}, "
                                 f"{sites.shape} for {k} rows")
            parts += [_bytes(xpos), _bytes(xquat), _bytes(sites)]
        parts[0] = _BLOCK_HEAD.pack(k, nbody, nsite)
        child.send(_BLOCK, parts)
        self._rows += k

    def _rows_of(self, block: LogBlock, k: int) -> np.ndarray:
        """The block's values as one C-contiguous (k, columns) array in the run's row layout:
        the block's own rows when it has them in that layout, else assembled from its
        fields (validating the block)."""
        import numpy as np

        ncol, layout = self._layout
        rows = block.rows
        if rows is not None and (block.layout is layout or block.layout == layout):
            if rows.shape != (k, ncol):
                raise ValueError(f"LogBlock rows: shape {rows.shape}, expected ({k}, {ncol})")
            return np.ascontiguousarray(rows, dtype=np.float64)
        rows = np.empty((k, ncol))
        for topic, name, c, width in layout:
            data = block.topics.get(topic)
            if data is None:
                raise KeyError(f"LogBlock has no topic {topic!r}")
            if name not in data:
                raise KeyError(f"LogBlock topic {topic!r} has no field {name!r}")
            arr = np.asarray(data[name], dtype=np.float64)
            if arr.shape[0] != k or arr.size != k * (width or 1):
                raise ValueError(f"{topic} {name}: shape {arr.shape}, expected "
                                 f"({k}{'' if width is None else f', {width}'})")
            if width is None:
                rows[:, c] = arr
            else:
                rows[:, c:c + width] = arr.reshape(k, width)
        return rows

    def close(self, status: str, reason: str | None = None) -> None:
        """Closes the log with the run's status and waits for the child to finish the file.

        Safe to call more than once (later calls do nothing).
        """
        if self._closed:
            return
        if self._requested is not None:  # an open requested, never awaited: its answer first
            try:
                self.open(self._requested[1])
            except Exception:  # noqa: BLE001 - it did not open: nothing to close
                pass
        self._closed = True
        child, self._child = self._child, None
        if child is None:
            return
        try:
            child.send(_CLOSE, [pickle.dumps((str(status), reason))])
            kind, body = child.answer()
            write_error = None
            while kind == _ERR_WRITE:  # a write failed after the last write() of this side
                write_error = _error(body)
                kind, body = child.answer()
        except BaseException:
            self._drop(child)
            raise
        if kind != _OK:
            self._drop(child)
            raise _error(body)
        _release(child)
        if write_error is not None:
            raise write_error

    @staticmethod
    def _drop(child: _Child) -> None:
        child.close_pipes()
        try:
            child.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.proc.kill()
            child.proc.wait()
        child.busy = False

    @property
    def rows_written(self) -> int:
        """Rows handed to the child (all of them are in the file once ``close`` returned)."""
        return self._rows


# ------------------------------------------------------------------- the child's side
def _child_main(kind: str | None = None) -> None:
    """The log-writing process: answers on a private copy of fd 1, reads from fd 0
    (``kind``: the recorder, :data:`KINDS`; default the first argument)."""
    import gc

    # the imports' objects live as long as the process: no collection during them, and
    # none scans them afterwards (forked from the command line, this is its state too)
    gc.disable()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    rfd, wfd = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(2, 1)  # whatever a library prints goes to standard error
    import importlib

    kind = kind or sys.argv[1]
    module, name = KINDS[kind]
    recorder_class = getattr(importlib.import_module(module), name)  # its libraries, at once
    for first in _FIRST_USE.get(kind, ()):
        importlib.import_module(first)
    gc.freeze()
    gc.enable()

    frames: queue.Queue = queue.Queue(maxsize=16)

    def read_exact(n: int) -> bytes | None:
        buf = bytearray()
        while len(buf) < n:
            chunk = os.read(rfd, min(n - len(buf), 1 << 20))
            if not chunk:
                return None
            buf += chunk
        return bytes(buf)

    def reader() -> None:  # keeps the pipe drained while the main thread writes
        while True:
            head = read_exact(_FRAME.size)
            if head is None:
                frames.put(None)
                return
            kind, n = _FRAME.unpack(head)
            body = read_exact(n) if n else b""
            if body is None:
                frames.put(None)
                return
            frames.put((kind, body))

    threading.Thread(target=reader, daemon=True).start()

    def answer(kind: int, body: bytes = b"") -> None:
        data = memoryview(_FRAME.pack(kind, len(body)) + body)
        while data:
            data = data[os.write(wfd, data):]

    def err_body(e: BaseException) -> bytes:
        return pickle.dumps((type(e).__name__, str(e)))

    rec = None
    layout: list = []
    failed: BaseException | None = None
    while True:
        frame = frames.get()
        if frame is None:  # the simulating process is gone: close what is open and leave
            if rec is not None:
                try:
                    rec.close("interrupted", "the simulating process ended before the "
                              "run's end")
                except Exception:  # noqa: BLE001 - nobody is left to tell
                    pass
            os._exit(0)
        kind, body = frame
        if kind == _OPEN:
            failed = None
            try:
                path, options, info = pickle.loads(body)
                rec = recorder_class(path, **options)
                rec.open(info)
                layout = _layout(info)
                answer(_OK)
            except Exception as e:  # noqa: BLE001 - reported to the simulating process
                rec = None
                answer(_ERR, err_body(e))
        elif kind == _BLOCK:
            if rec is None or failed is not None:
                continue
            try:
                rec.write(_decode_block(body, layout))
            except Exception as e:  # noqa: BLE001
                failed = e
                answer(_ERR_WRITE, err_body(e))
        elif kind == _CLOSE:
            status, reason = pickle.loads(body)
            if rec is None:
                answer(_OK)
                continue
            try:
                if failed is not None:
                    status, reason = "diverged", (f"internal error: {type(failed).__name__}: "
                                                  f"{failed}")
                rec.close(status, reason)
                answer(_OK)
            except Exception as e:  # noqa: BLE001
                answer(_ERR, err_body(e))
            rec = None


def _decode_block(body: bytes, layout) -> LogBlock:
    import numpy as np

    from .base import LogBlock, row_views

    ncol, row_layout = layout
    k, nbody, nsite = _BLOCK_HEAD.unpack_from(body, 0)
    pos = _BLOCK_HEAD.size
    time_ns = np.frombuffer(body, dtype=np.int64, count=k, offset=pos)
    pos += 8 * k
    rows = np.frombuffer(body, dtype=np.float64, count=k * ncol, offset=pos).reshape(k, ncol)
    pos += 8 * k * ncol
    poses = {}
    if nbody >= 0:
        for key, shape in (("body_xpos", (k, nbody, 3)), ("body_xquat", (k, nbody, 4)),
                           ("site_xpos", (k, nsite, 3))):
            n = int(np.prod(shape))
            poses[key] = np.frombuffer(body, dtype=np.float64, count=n,
                                       offset=pos).reshape(shape)
            pos += 8 * n
    return LogBlock(time_ns=time_ns, topics=row_views(rows, row_layout), poses=poses,
                    rows=rows, layout=row_layout)
