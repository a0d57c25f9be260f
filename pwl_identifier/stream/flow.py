"""Flow control for the lossless fast modes: readers publish their progress, writers wait for it.

Why: a DDS reader acknowledges a reliable sample once it is in its history, not once the
application took it. A writer that waits only for acknowledgements (``wait_for_all_acked``) can
still outrun a slow keep-last reader, whose history then drops the oldest samples unseen (issue
14: 2380-3032 of 6000 messages reached a slower identifier). QoS alone gives losslessness only
with keep-all on *both* sides (then a slow reader's history grows without bound, or, with
resource limits, the writer blocks). The fast modes (``pwl_sim_node -p realtime:=false``,
``pwl_bag play --fast``) therefore pace themselves by what the readers report as *taken*:

* A reader (``pwl_identifier_node``) publishes on the relative topic :data:`PROGRESS_TOPIC`
  (``sensor_msgs/msg/JointState``, reliable, keep-last 1): ``header.stamp`` = the oldest, over
  its sample topics, of the ``header.stamp`` of the last message its callback took on that
  topic; ``header.frame_id`` = its fully qualified node name; ``name`` = its sample topics,
  ``position`` = messages taken per topic since it started (``name`` and ``position`` empty
  before it took a message on every topic), ``effort`` = its subscriptions' keep-last depth
  (per topic).
* A writer keeps at most ``credit`` messages *in flight* (published, stamp later than the
  slowest reader's progress); ``credit`` is the smaller of its own keep-last depth and half the
  readers' depth. It sends nothing while a reader it has discovered (a publisher of the topic)
  was not heard from yet. With no
  reader publishing progress the writer falls back to waiting for acknowledgements, which is
  lossless only for subscribers with a keep-all history (or one deep enough for the run).
* At the end the writer waits for the readers to take everything; what they did not is counted
  and reported (``not delivered``).

This module is the ROS-free part (the contract and the writer's bookkeeping), used by the
identifier node, the simulator node and the bag player.
"""
from __future__ import annotations

from collections import deque

__all__ = ['PROGRESS_TOPIC', 'PROGRESS_PERIOD_S', 'ProgressReport', 'FlowControl']

#: Relative topic of the readers' progress (in the namespace of the sample topics).
PROGRESS_TOPIC = 'input_progress'
#: A reader publishes its progress this often while it takes messages (and every 0.5 s idle).
PROGRESS_PERIOD_S = 0.01


class ProgressReport:
    """The reader side: what its callbacks took, per sample topic (see the module docstring)."""

    def __init__(self, topics, depth: int):
        self.topics = list(topics)
        self.depth = int(depth)
        self.last_stamp = {t: None for t in self.topics}
        self.taken = {t: 0 for t in self.topics}
        self._changed = False

    def took(self, topic: str, stamp_ns: int) -> None:
        """Record that a message of ``topic`` stamped ``stamp_ns`` was taken."""
        self.last_stamp[topic] = int(stamp_ns)
        self.taken[topic] += 1
        self._changed = True

    def stamp_ns(self) -> int | None:
        """The progress: the oldest last-taken stamp over the topics (None before every topic
        took a message)."""
        s = list(self.last_stamp.values())
        return None if any(v is None for v in s) else min(s)

    def pop_changed(self) -> bool:
        """True once after each change (the reader publishes then)."""
        ch, self._changed = self._changed, False
        return ch


class FlowControl:
    """The writer side: messages in flight against the readers' reported progress.

    Parameters
    ----------
    depth : int
        The writer's keep-last depth per topic (the most messages in flight on a topic).
    per_stamp : int, optional
        Messages the writer counts per sample time (1 when one :meth:`on_sent` covers every
        topic; the number of sample topics when each topic's message is counted).
    """

    def __init__(self, depth: int, per_stamp: int = 1):
        self.depth = max(1, int(depth))
        self.per_stamp = max(1, int(per_stamp))
        self._progress: dict[str, int | None] = {}    # reader -> progress stamp (ns)
        self._heard: dict[str, float] = {}             # reader -> when last heard from
        self._depths: dict[str, int] = {}
        self.n_readers = 0
        self._flight: deque = deque()                  # stamps of messages not yet taken by all
        self.sent = 0
        self.not_delivered = 0     # messages in flight when the last reader left

    # readers
    def on_progress(self, reader: str, stamp_ns: int | None, depth: int | None = None,
                    now: float = 0.0) -> None:
        """A progress message from ``reader`` (``stamp_ns`` None: it took nothing yet) at
        ``now`` (a monotonic time, s)."""
        self._progress[reader] = stamp_ns
        self._heard[reader] = now
        if depth:
            self._depths[reader] = int(depth)
        self._pop()

    def set_reader_count(self, n: int) -> None:
        """How many readers publish progress now (from the graph). Readers not heard from yet
        count as having taken nothing; when fewer are left than heard from, the ones heard
        from longest ago are forgotten (a live reader reports at least every 0.5 s)."""
        self.n_readers = max(0, int(n))
        extra = len(self._progress) - self.n_readers
        if extra > 0:
            for r in sorted(self._heard, key=self._heard.get)[:extra]:
                del self._progress[r], self._heard[r]
                self._depths.pop(r, None)
        if not self.n_readers:
            # the last reader left: what it had not taken is not delivered
            self.not_delivered += self.restart()
        self._pop()

    @property
    def readers(self) -> list[str]:
        """The readers heard from (their ``frame_id``: fully qualified node names)."""
        return sorted(self._progress)

    @property
    def credit(self) -> int:
        """Most messages in flight: the writer's depth, at most half the readers' depth."""
        c = self.depth
        for d in self._depths.values():
            c = min(c, max(1, d // 2))
        return c * self.per_stamp

    def progress_ns(self) -> int | None:
        """The slowest reader's progress (None when one has taken nothing, or no reader)."""
        if not self._progress or len(self._progress) < self.n_readers:
            return None
        v = list(self._progress.values())
        return None if any(x is None for x in v) else min(v)

    def _pop(self) -> None:
        p = self.progress_ns()
        if p is None:
            return
        fl = self._flight
        while fl and fl[0] <= p:
            fl.popleft()

    # messages
    def may_send(self) -> bool:
        """True when one more message may be published (never before every reader on the
        graph was heard from: its depth bounds the credit)."""
        return len(self._progress) >= self.n_readers and len(self._flight) < self.credit

    def on_sent(self, stamp_ns: int) -> None:
        """A message stamped ``stamp_ns`` (stamps not decreasing) was published."""
        self._flight.append(int(stamp_ns))
        self.sent += 1
        self._pop()

    def in_flight(self) -> int:
        """Messages published and not yet taken by every reader."""
        return len(self._flight)

    def restart(self) -> int:
        """Forget what is in flight (the stamps jump back, e.g. a looped bag); returns how many
        messages were still unconfirmed."""
        n = len(self._flight)
        self._flight.clear()
        return n
