"""Shared plumbing of the emulated devices: a worker thread serving one pseudo-terminal pair."""

from __future__ import annotations

import os


class PtyDevice:
    """Mixin: ``close()`` stops the thread (``self._stop``, ``self._thread``) and closes both
    pty ends (``self._master``, ``self._slave``); usable as a context manager."""

    def close(self) -> None:
        """Stop the thread and close both pty ends."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
