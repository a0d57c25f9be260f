"""The sample topics' messages for a chunk of simulation, as CDR bytes (no ROS import).

Shared by the node (``Publisher.publish(bytes)``) and the bag writer of ``pwl_simulate``, so a
recording of the node and a bag written by the tool carry the same bytes.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from pwl_identifier.io import cdr
from pwl_identifier.io.bag.format import JOINT_STATE_TYPE, TRAJECTORY_TYPE
from pwl_identifier.contract import SAMPLE_TOPICS, TOPIC_FIELD
from pwl_identifier.method.system import SystemDescription

from .simulation import Simulation

__all__ = ['SAMPLE_TOPICS', 'TRAJECTORY_TYPE', 'JOINT_STATE_TYPE', 'sample_times_ns',
           'encode_messages', 'encode_truth', 'truth_layout']


def sample_times_ns(k0: int, n: int, rate_hz: float, start_ns: int = 0) -> np.ndarray:
    """Time of samples ``k0 .. k0 + n - 1`` in ns: ``start_ns + round(k * 1e9 / rate_hz)``.

    Computed from the sample index (no accumulation), so stamps never drift.
    """
    k = np.arange(k0, k0 + n, dtype=np.float64)
    return int(start_ns) + np.rint(k * (1e9 / rate_hz)).astype(np.int64)


def encode_messages(chunk: Simulation, samples_per_message: int,
                    start_ns: int = 0) -> Iterator[tuple[int, dict[str, bytes]]]:
    """Split ``chunk`` into messages of ``samples_per_message`` samples (the last may be short).

    Yields
    ------
    stamp_ns, messages : int, dict
        ``header.stamp`` of the message (its first sample's time) and the CDR bytes per relative
        topic name of :data:`SAMPLE_TOPICS`.
    """
    n = chunk.n_samples
    times = sample_times_ns(chunk.k0, n, chunk.rate_hz, start_ns)
    dofs, forced = list(chunk.dofs), list(chunk.forced)
    data = {'acceleration': chunk.acceleration, 'velocity': chunk.velocity,
            'displacement': chunk.displacement, 'force': chunk.force}
    spm = int(samples_per_message)
    for i in range(0, n, spm):
        t = times[i:i + spm]
        stamp = int(t[0])
        offsets = t - stamp
        out = {}
        for topic, fld in TOPIC_FIELD.items():
            names = forced if topic == 'force' else dofs
            out[topic] = cdr.encode_joint_trajectory(stamp, names, offsets, fld,
                                                     data[topic][i:i + spm])
        yield stamp, out


def truth_layout(desc: SystemDescription) -> tuple[list[str], list[float]]:
    """``(names, values)`` of the truth message: every parameter name of ``desc``, its value."""
    truth = desc.require_truth('the truth topic')
    names = desc.parameter_names()
    return names, [float(truth[k]) for k in names]


def encode_truth(desc: SystemDescription, stamp_ns: int = 0) -> bytes:
    """The ``~/truth`` JointState: ``name[i]`` parameter names, ``position[i]`` true values."""
    names, values = truth_layout(desc)
    return cdr.encode_joint_state(stamp_ns, names, values)
