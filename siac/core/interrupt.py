"""Ctrl-C handling for long loops: the first SIGINT only sets a flag, which the loop checks between two
steps (so no update or buffer write is left half done); a second SIGINT before that check interrupts at once
(the session then keeps the last checkpoint, the state in memory being half updated). SIGTERM (what
``kill``, a batch scheduler or a container stop sends) asks for the same stop, so the run checkpoints where
it stands, but never interrupts at once, however often it comes: a process may get it both from a kill of
its process group and from its parent passing it on, and a stop without a checkpoint is SIGKILL's job."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

#: The signals that ask a run to stop at the next check.
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(Exception):
    """Raised by :meth:`GracefulInterrupt.check` after Ctrl-C."""


class GracefulInterrupt:
    def __init__(self) -> None:
        self._flag = threading.Event()
        self._previous: dict[int, object] = {}

    def __enter__(self) -> GracefulInterrupt:
        if threading.current_thread() is threading.main_thread():
            for signum in SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, signal.SIG_DFL if previous is None else previous)
        self._previous = {}
        self._flag.clear()

    def _handle(self, signum, frame) -> None:
        if self._flag.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self._flag.set()

    def check(self) -> None:
        """Raise :class:`Interrupted` if Ctrl-C was pressed (or SIGTERM received) since the last check."""
        if self._flag.is_set():
            self._flag.clear()
            raise Interrupted


@contextlib.contextmanager
def sigterm_as_keyboard_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt as Ctrl-C does (in the main thread; elsewhere the
    block changes nothing), so a process that stops its children on Ctrl-C does the same on ``kill``."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum, frame) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
