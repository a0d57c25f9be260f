"""``sensor_msgs/msg/JointState`` (the truth and the estimates) in CDR."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pwl_identifier.io.cdr.wire import CdrReader, CdrWriter

__all__ = ['JointStateData', 'encode_joint_state', 'decode_joint_state']


def encode_joint_state(stamp_ns: int, names, position, velocity=(), effort=(),
                       frame_id: str = '') -> bytes:
    """Serialise a ``sensor_msgs/msg/JointState``.

    Parameters
    ----------
    stamp_ns : int
        ``header.stamp`` in ns.
    names : sequence of str
        ``name``.
    position, velocity, effort : array_like of float
        The three float64 sequences (any lengths, as the message allows).
    frame_id : str, optional
        ``header.frame_id``.
    """
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.strings(list(names))
    w.f64seq(position)
    w.f64seq(velocity)
    w.f64seq(effort)
    return bytes(w.buf)


@dataclass
class JointStateData:
    """A decoded ``sensor_msgs/msg/JointState`` (arrays float64, times in ns)."""

    stamp_ns: int
    frame_id: str
    names: list
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def as_dict(self) -> dict:
        """``{name[i]: position[i]}`` (the layout of the truth and the estimates)."""
        return {nm: float(v) for nm, v in zip(self.names, self.position)}


def decode_joint_state(buf) -> JointStateData:
    """Deserialise a ``sensor_msgs/msg/JointState`` (CDR with encapsulation header).

    Raises
    ------
    CdrError
        If the buffer is truncated or malformed.
    """
    r = CdrReader(buf, 'JointState')
    stamp = r.time_ns('header.stamp')
    frame = r.string('header.frame_id')
    names = r.strings('name')
    pos = r.f64seq('position')
    vel = r.f64seq('velocity')
    eff = r.f64seq('effort')
    return JointStateData(stamp, frame, names, pos, vel, eff)
