"""A numpy CDR codec for the project's hot-path messages (no ROS import).

The wire format is XCDR1 little endian ("plain CDR"), exactly what rclpy / Fast DDS produce: a
four-byte encapsulation header ``00 01 00 00`` followed by the message, every primitive aligned
to its own size (at most 8) relative to the first byte after the header; a string is a
``uint32`` length that counts the terminating NUL, the UTF-8 bytes and the NUL; a sequence is a
``uint32`` element count followed by the elements (an empty sequence adds no alignment).

Two message types are handled:

* ``trajectory_msgs/msg/JointTrajectory`` (the sample topics; :mod:`.trajectory`, and
  :mod:`.batch` for many messages of one layout at once). Encoding writes only the one field
  of each point a topic carries (see :data:`TOPIC_FIELD`); decoding reads any layout and is
  vectorised when all points share one layout (the common case, :mod:`.layout`), so the cost
  does not grow with a Python loop over points.
* ``sensor_msgs/msg/JointState`` (the truth and the estimates; :mod:`.joint_state`).

Times are integer nanoseconds. A ``builtin_interfaces`` time is ``int32 sec`` plus
``uint32 nanosec`` with ``0 <= nanosec < 1e9``; negative times have a negative ``sec``
(:mod:`.wire`: the primitives).

Note: rclpy's ``serialize_message`` (rmw_fastrtps) returns a buffer sized by its size *estimate*
and leaves alignment padding uninitialised, so its bytes can carry garbage in padding and after
the end of the message. This encoder writes zero padding and no trailing bytes; the decoder
ignores bytes after the end of the message.
"""
from pwl_identifier.contract import TOPIC_FIELD
from pwl_identifier.io.cdr.batch import TrajectoryBatch, decode_joint_trajectory_batch
from pwl_identifier.io.cdr.joint_state import (JointStateData, decode_joint_state,
                                               encode_joint_state)
from pwl_identifier.io.cdr.trajectory import (FIELDS, TrajectoryBlock, decode_joint_trajectory,
                                              encode_joint_trajectory)
from pwl_identifier.io.cdr.wire import (ENCAPSULATION, CdrError, header_stamp_ns, ns_to_time,
                                        time_to_ns)

__all__ = [
    'FIELDS', 'TOPIC_FIELD', 'CdrError', 'TrajectoryBlock', 'JointStateData',
    'encode_joint_trajectory', 'decode_joint_trajectory', 'encode_joint_state',
    'decode_joint_state', 'ns_to_time', 'time_to_ns', 'TrajectoryBatch',
    'decode_joint_trajectory_batch', 'header_stamp_ns', 'ENCAPSULATION',
]
