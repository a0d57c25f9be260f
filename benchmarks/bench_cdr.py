"""The numpy CDR codec against rclpy's serialisation for one 100-point, 3-joint JointTrajectory.

Run: ``. scripts/ros_env.sh && .venv/bin/python benchmarks/bench_cdr.py``

Both sides start from / end in numpy arrays (what the simulator has and the identifier needs):
rclpy's figures include building the Python message (encode) or reading its fields into arrays
(decode), and are also shown for the bare ``serialize_message`` / ``deserialize_message`` call.
"""
import timeit

import numpy as np
from builtin_interfaces.msg import Duration
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from pwl_identifier.io.cdr import decode_joint_trajectory, encode_joint_trajectory

K, N = 100, 3
NAMES = ['x1', 'x2', 'x3']
STAMP = 1_700_000_000_123_456_789
OFFSETS = np.arange(K, dtype=np.int64) * 1_000_000
VALUES = np.random.default_rng(0).standard_normal((K, N))


def rclpy_build_and_serialize():
    m = JointTrajectory()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(STAMP, 1_000_000_000)
    m.joint_names = NAMES
    pts = []
    for o, row in zip(OFFSETS.tolist(), VALUES):
        p = JointTrajectoryPoint()
        p.positions = row
        p.time_from_start = Duration(sec=o // 1_000_000_000, nanosec=o % 1_000_000_000)
        pts.append(p)
    m.points = pts
    return serialize_message(m)


def rclpy_deserialize_to_arrays(buf):
    m = deserialize_message(buf, JointTrajectory)
    vals = np.array([p.positions for p in m.points])
    offs = np.array([p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
                     for p in m.points], np.int64)
    return vals, offs


def ours_encode():
    return encode_joint_trajectory(STAMP, NAMES, OFFSETS, 'positions', VALUES)


def best(fn, *args, number=None):
    t = timeit.Timer(lambda: fn(*args))
    if number is None:
        number, _ = t.autorange()
    return min(t.repeat(5, number)) / number


def main():
    buf = ours_encode()
    assert rclpy_deserialize_to_arrays(buf)[0].tolist() == VALUES.tolist()
    msg = deserialize_message(buf, JointTrajectory)
    rows = [
        ('encode  ours (arrays -> bytes)', best(ours_encode)),
        ('encode  rclpy build msg + serialize_message', best(rclpy_build_and_serialize)),
        ('encode  rclpy serialize_message only', best(serialize_message, msg)),
        ('decode  ours (bytes -> arrays)', best(decode_joint_trajectory, buf)),
        ('decode  rclpy deserialize_message + arrays', best(rclpy_deserialize_to_arrays, buf)),
        ('decode  rclpy deserialize_message only',
         best(deserialize_message, buf, JointTrajectory)),
    ]
    print(f'JointTrajectory, {K} points x {N} joints, {len(buf)} bytes')
    for name, t in rows:
        print(f'  {name:46s} {t * 1e6:9.1f} us')
    e, d = rows[0][1], rows[3][1]
    print(f'  encode speed-up vs rclpy (with msg build):   {rows[1][1] / e:6.1f}x'
          f'   (vs serialize only: {rows[2][1] / e:.1f}x)')
    print(f'  decode speed-up vs rclpy (with arrays):      {rows[4][1] / d:6.1f}x'
          f'   (vs deserialize only: {rows[5][1] / d:.1f}x)')


if __name__ == '__main__':
    main()
