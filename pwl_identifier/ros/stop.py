"""SIGINT/SIGTERM as a request to stop, for the recorder (no ROS import: installed first)."""
from __future__ import annotations

import signal

__all__ = ['StopRequest']


class StopRequest:
    """Turns SIGINT and SIGTERM into a flag, so that a signal at any moment -- while the
    tool is still importing rclpy, creating its node, or writing under load -- ends in a
    finished file and a clean exit instead of an exception raised wherever the signal lands.

    Use as a context manager (the previous handlers come back on exit); ``bool(stop)`` is
    true once a signal came, ``stop.signal`` is its number.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signal: int | None = None
        self._old: dict = {}

    def _on_signal(self, signum, frame):
        self.signal = signum

    def install(self) -> 'StopRequest':
        for s in self.SIGNALS:
            self._old[s] = signal.signal(s, self._on_signal)
        return self

    def restore(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old.clear()

    def __enter__(self):
        return self.install()

    def __exit__(self, *exc):
        self.restore()

    def __bool__(self) -> bool:
        return self.signal is not None
