"""The push-to-talk key: Enter on a terminal, read in a thread, each press stamped with the host time.

A terminal delivers a key only with Enter unless it is put in raw mode, which would take the
terminal from the operator (and from Ctrl-C); so the key is Enter, and each press toggles: the
first starts a command, the next ends it.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["KeyReader"]


class KeyReader:
    """Reads lines from ``stream`` in a daemon thread; :meth:`poll` returns the host times of the presses since.

    Args:
        stream: a text stream (``sys.stdin``); each line is one press.
        clock: the host clock (:func:`time.monotonic`).
    """

    def __init__(self, stream: TextIO, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.stream, self.clock = stream, clock
        self._presses: queue.SimpleQueue[float] = queue.SimpleQueue()
        self.closed = False  # the stream ended (EOF): no more presses will come
        self._thread = threading.Thread(target=self._run, name="navir-keys", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        # A daemon thread: a blocking readline cannot be interrupted, and must not keep the process alive.
        try:
            for _ in iter(self.stream.readline, ""):
                self._presses.put(self.clock())
        except (OSError, ValueError):  # the stream was closed under the reader
            pass
        self.closed = True

    def poll(self) -> list[float]:
        """Host times of the presses read since the last call, in order."""
        out = []
        while True:
            try:
                out.append(self._presses.get_nowait())
            except queue.Empty:
                return out
