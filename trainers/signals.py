"""Stop a training loop cleanly on SIGINT / SIGTERM.

:class:`StopOnSignal` replaces the two handlers while a loop runs: the first signal only records
itself (:attr:`StopOnSignal.signum`), so the loop finishes its current step, writes its final
checkpoint and summary and returns; a second one raises :class:`KeyboardInterrupt` (a user who
insists). The previous handlers come back on exit. A signal the process ignores (``nohup``, a
background job of a shell) stays ignored. Outside the main thread (a launcher's worker) handlers
cannot be set, and it does nothing.
"""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType, TracebackType
from typing import Any

__all__ = ["StopOnSignal", "exit_code"]

log = logging.getLogger(__name__)

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signame: str) -> int:
    """The shell's exit status of a process stopped by ``signame`` (``"SIGINT"`` → 130)."""
    return 128 + int(signal.Signals[signame])


class StopOnSignal:
    """Context manager: record the first SIGINT / SIGTERM instead of dying (see the module)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    @property
    def stopped(self) -> bool:
        """Whether a signal arrived."""
        return self.signum is not None

    @property
    def name(self) -> str | None:
        """``"SIGINT"`` / ``"SIGTERM"``, or ``None``."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        log.warning(
            "%s: finishing the current step, then the final checkpoint and summary "
            "(again to stop at once)",
            signal.Signals(signum).name,
        )

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                if signal.getsignal(sig) is signal.SIG_IGN:
                    continue  # ignored on purpose (nohup, a background job): leave it so
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}
