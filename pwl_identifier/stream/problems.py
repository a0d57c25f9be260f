"""Problems of a stream, counted per kind between two reports (no ROS here).

The aligner (:mod:`pwl_identifier.stream.align`) and the identifier node add problems as they
happen; a report (``/diagnostics``) takes them: however many happen between two reports, each kind
is reported with its count, the samples it dropped and its newest message.
"""
from __future__ import annotations

import threading
from typing import NamedTuple, Sequence

__all__ = ['Problem', 'ProblemLog', 'short_list']


def short_list(items: Sequence, limit: int = 8) -> str:
    """``items`` as a list for a message, at most ``limit`` shown: ``['a', 'b', ...] and 19998
    more`` (a hostile message must not blow up a log line or /diagnostics)."""
    items = list(items)
    if len(items) <= limit:
        return repr(items)
    return f'{repr(items[:limit])[:-1]}, ...] and {len(items) - limit} more'


class Problem(NamedTuple):
    """Problems of one kind since the last :meth:`ProblemLog.take`.

    ``message`` is the newest one, ``count`` how many there were, ``samples`` how many samples
    they dropped in total (0 for problems that drop nothing).
    """

    kind: str
    message: str
    count: int = 1
    samples: int = 0


class ProblemLog:
    """Problems counted per kind until taken: however many happen between two reports, each
    kind is reported with its count and its newest message (bounded: one entry per kind).
    Thread-safe (a node adds from its fitting thread and takes from its timer)."""

    MAX_MESSAGE = 400

    def __init__(self):
        self._kinds: dict = {}
        self._lock = threading.Lock()

    def add(self, kind: str, message: str, samples: int = 0):
        if len(message) > self.MAX_MESSAGE:
            message = message[:self.MAX_MESSAGE - 3] + '...'
        with self._lock:
            count, n, _ = self._kinds.get(kind, (0, 0, ''))
            self._kinds[kind] = (count + 1, n + int(samples), message)

    def take(self) -> list[Problem]:
        """The problems since the last take, one per kind (and forget them)."""
        with self._lock:
            kinds, self._kinds = self._kinds, {}
        return [Problem(k, m, c, n) for k, (c, n, m) in kinds.items()]

    def __len__(self) -> int:
        return len(self._kinds)
