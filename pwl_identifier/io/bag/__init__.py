"""rosbag2-compatible MCAP bags: write, read (fast), recover, record, play, inspect.

The file format is what rosbag2's MCAP storage writes on ROS 2 Jazzy (see :mod:`.format`), so a
bag written here plays with ``ros2 bag play`` and opens in Foxglove, and a bag recorded by
``ros2 bag record -s mcap`` reads here. The modules import no ROS: ``format`` (the rosbag2
conventions), ``mcap_records`` and ``mcap_io`` (MCAP records, a mapped file), ``writer``,
``reader`` (any bag by path) with ``file_reader`` (one file), ``directory`` (a rosbag2
directory) and ``samples`` (the sample arrays), ``recover``, ``info``. The ROS 2 nodes that
record and play bags are :mod:`pwl_identifier.ros.record` and :mod:`pwl_identifier.ros.play`;
``pwl_bag`` is :mod:`pwl_identifier.cli.bag`.
"""
from pwl_identifier._lazy import lazy_exports

# Exported names and their modules, imported on first use (PEP 562), so that ``pwl_bag`` is up
# (and handles SIGINT) before numpy and the readers are imported.
_EXPORTS = {name: 'format' for name in (
    'DEFAULT_QOS', 'DIAGNOSTIC_ARRAY_TYPE', 'JOINT_STATE_TYPE', 'SAMPLE_QOS', 'SAMPLE_TOPICS',
    'TRAJECTORY_TYPE', 'TRUTH_QOS', 'BagError', 'QosProfile', 'message_definition')}
_EXPORTS.update({name: 'reader' for name in (
    'open_bag', 'iter_messages', 'read_samples', 'read_truth')})
_EXPORTS.update({'BagReader': 'file_reader', 'BagDirectoryReader': 'directory',
                 'BagSamples': 'samples', 'TopicSamples': 'samples'})
_EXPORTS.update({name: 'writer' for name in ('BagWriter', 'BagDirectoryWriter')})


__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS)

__all__ = [
    'BagError', 'BagWriter', 'BagDirectoryWriter', 'BagReader', 'BagDirectoryReader',
    'open_bag', 'BagSamples', 'TopicSamples', 'QosProfile',
    'iter_messages', 'read_samples', 'read_truth', 'message_definition',
    'SAMPLE_TOPICS', 'TRAJECTORY_TYPE', 'JOINT_STATE_TYPE', 'DIAGNOSTIC_ARRAY_TYPE',
    'SAMPLE_QOS', 'TRUTH_QOS', 'DEFAULT_QOS',
]
