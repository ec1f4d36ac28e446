"""A recorder whose ``write`` runs on a thread of its own, one block behind the caller.

:class:`ThreadedRecorder` wraps any recorder (the MCAP recorder, in a run directory):
``write(block)`` waits until the previous block is written, hands over a copy of this one
and returns; the wrapped recorder writes it while the caller simulates the next block.
The compiled parts of the MCAP recorder (the JSON layout, zstd, the file writes) release
the GIL, so on a second core the log costs the simulation little more than the copy.

What is written is what the wrapped recorder writes, in the same order: the blocks go
through one thread, one at a time. The log lags the caller by at most one block (1 s
simulated in a run, :data:`hydrocascade.sim.CHECKS_PER_BLOCK` check blocks), which is then
what a hard kill can lose beyond the recorder's own chunk in progress. ``open`` and
``close`` run on the caller's thread; ``close`` waits for the last block first. An error
of a background ``write`` is raised by the next ``write`` or by ``close`` (which then
closes the log as diverged, with the error as the reason).
"""

from __future__ import annotations

import threading

from .base import LogBlock, Recorder, RunInfo

__all__ = ["ThreadedRecorder"]


class ThreadedRecorder:
    """Runs ``inner.write`` on a worker thread (see the module docstring)."""

    def __init__(self, inner: Recorder, name: str = "hydrocascade-log") -> None:
        self.inner = inner
        self.name = name
        self._thread: threading.Thread | None = None
        self._block: LogBlock | None = None
        self._wake = threading.Condition()
        self._idle = True  # no block in hand
        self._stop = False
        self._error: BaseException | None = None

    def open(self, info: RunInfo) -> None:
        self.inner.open(info)
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._block is None and not self._stop:
                    self._wake.wait()
                if self._block is None:  # stopped
                    return
                block = self._block
            try:
                self.inner.write(block)
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                self._error = e
            with self._wake:
                self._block = None
                self._idle = True
                self._wake.notify_all()

    def _wait_idle(self) -> None:
        with self._wake:
            while not self._idle:
                self._wake.wait()

    def write(self, block: LogBlock) -> None:
        if self._thread is None:
            raise RuntimeError(f"ThreadedRecorder({self.inner!r}) is not open")
        if len(block) == 0:
            return
        self._wait_idle()
        if self._error is not None:  # the caller hears of it once, here
            error, self._error = self._error, None
            raise error
        copy = block.copy()  # the caller reuses its buffers
        with self._wake:
            self._block = copy
            self._idle = False
            self._wake.notify_all()

    def close(self, status: str, reason: str | None = None) -> None:
        """Waits for the last block, then closes the wrapped recorder. Safe to call more
        than once."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._wait_idle()
            with self._wake:
                self._stop = True
                self._wake.notify_all()
            thread.join()
        error, self._error = self._error, None
        if error is not None:
            self.inner.close("diverged", f"internal error: {type(error).__name__}: {error}")
            raise error
        self.inner.close(status, reason)

    @property
    def rows_written(self) -> int:
        return int(getattr(self.inner, "rows_written", 0))
