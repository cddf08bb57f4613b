"""Stopping a long run on request without losing its steps.

While a fluid or powder run is going, SIGINT (Ctrl-C) or SIGTERM (``kill``, a batch
system's time limit) asks it to stop at its next step boundary (a powder run: at its next
recording): the run writes a checkpoint
there, says so and stops, so that ``ferrox resume RUN_DIR`` continues bit for bit from that
step (a checkpoint can be taken at any step, as the runs' ``stop_after`` tests show). A
second Ctrl-C stops at once, keeping the checkpoint written before it. A signal is acted on
when the current chunk of steps returns to Python (at most about ``PROGRESS_SECONDS / 2`` of
wall time in a run with progress lines).

Handlers are installed only in the main thread (runs on Dask workers keep their worker's
handling), and a signal the process was started with ignored (SIGINT for a job started with
``&`` from a script) stays ignored.
"""

from __future__ import annotations

import signal
import threading


class RunInterrupted(KeyboardInterrupt):
    """A run stopped on request at ``step``, its checkpoint written to ``checkpoint``;
    ``signum`` is the signal that asked (the command's exit status is 128 + it)."""

    def __init__(self, step: int, checkpoint, signum: int):
        self.step, self.checkpoint, self.signum = int(step), checkpoint, int(signum)
        super().__init__(f"stopped on {signal.Signals(signum).name} at step {step}, checkpoint written ({checkpoint})")


class StopRequest:
    """Context manager: while active, SIGINT and SIGTERM set :attr:`signum` instead of
    stopping the process (a second SIGINT raises KeyboardInterrupt at once). True once a
    stop was asked for."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def __bool__(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame):
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                if signal.getsignal(s) is signal.SIG_IGN:
                    continue
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> bool:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()
        return False
