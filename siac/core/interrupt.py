"""Ctrl-C handling for long loops: the first SIGINT only sets a flag, which the loop checks between two
steps (so no update or buffer write is left half done); a second SIGINT interrupts at once."""

from __future__ import annotations

import signal
import threading


class Interrupted(Exception):
    """Raised by :meth:`GracefulInterrupt.check` after Ctrl-C."""


class GracefulInterrupt:
    def __init__(self) -> None:
        self._flag = threading.Event()
        self._previous = None

    def __enter__(self) -> GracefulInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        self._flag.clear()

    def _handle(self, signum, frame) -> None:
        if self._flag.is_set():
            raise KeyboardInterrupt
        self._flag.set()

    def check(self) -> None:
        """Raise :class:`Interrupted` if Ctrl-C was pressed since the last check."""
        if self._flag.is_set():
            self._flag.clear()
            raise Interrupted
