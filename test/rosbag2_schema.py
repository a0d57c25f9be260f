"""rosbag2 Jazzy's metadata schema (version 9), written down from rosbag2's source, as a checker.

Source read (not copied): ros2/rosbag2, tag 0.26.5 (the Jazzy release line 0.26.x):

* ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``: ``convert<BagMetadata>::decode``,
  ``convert<TopicInformation>``, ``convert<TopicMetadata>::decode`` (``version >= 9``: the
  ``offered_qos_profiles`` node is decoded as a *sequence* of QoS maps; ``version 4..8``: as a
  YAML *string*), ``convert<FileInformation>``, ``convert<std::chrono::nanoseconds>``,
  ``convert<time_point>``, the ``custom_data`` string map;
* ``rosbag2_storage/src/rosbag2_storage/qos.cpp``: ``convert<rclcpp::QoS>::decode`` (policies
  as strings in version 9, ``rmw_qos_*_policy_from_str``; ``depth`` read as ``int`` when the
  history is ``keep_last``; durations ``rmw_time_t`` as ``{sec, nsec}`` of ``uint64``;
  ``avoid_ros_namespace_conventions`` as ``bool``);
* ``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp``: ``metadata.yaml`` holds the
  BagMetadata under the key ``rosbag2_bagfile_information``;
* ``rosbag2_storage_mcap/src/mcap_storage.cpp``: the MCAP metadata record ``rosbag2``, key
  ``serialized_metadata`` (the BagMetadata YAML without the wrapper key); each channel's
  ``offered_qos_profiles`` metadata is a YAML string parsed as the same QoS sequence.

yaml-cpp's ``as<T>()`` decides the types: ``as<std::string>()`` needs a scalar (a map, a list or
null throws ``bad conversion``), ``as<uint64_t>()`` a non-negative integer scalar,
``as<int>()`` an integer that fits 32 bits, ``as<bool>()`` a YAML boolean. In Python (PyYAML
loads the text the same way) these are ``str``, ``int >= 0``, ``int``, ``bool``; a ``bool`` is
never accepted as an ``int`` (yaml-cpp does not convert ``true`` to a number).
"""
import yaml

__all__ = ['check_bag_metadata', 'check_metadata_file', 'check_serialized_metadata',
           'check_qos_sequence']

U64 = 'uint64'
I32 = 'int32'
STR = 'string'
BOOL = 'bool'

#: rmw_qos_*_policy_to_str names (rmw/qos_string_conversions) plus "unknown" that rosbag2 writes
POLICIES = {
    'history': {'system_default', 'keep_last', 'keep_all', 'unknown'},
    'reliability': {'system_default', 'reliable', 'best_effort', 'best_available', 'unknown'},
    'durability': {'system_default', 'transient_local', 'volatile', 'best_available', 'unknown'},
    'liveliness': {'system_default', 'automatic', 'manual_by_topic', 'best_available', 'unknown'},
}

RMW_TIME = {'sec': U64, 'nsec': U64}
QOS = {
    'history': STR, 'depth': I32, 'reliability': STR, 'durability': STR,
    'deadline': RMW_TIME, 'lifespan': RMW_TIME, 'liveliness': STR,
    'liveliness_lease_duration': RMW_TIME, 'avoid_ros_namespace_conventions': BOOL,
}
NANOSECONDS = {'nanoseconds': U64}
TIME_POINT = {'nanoseconds_since_epoch': U64}
TOPIC_METADATA = {
    'name': STR, 'type': STR, 'serialization_format': STR,
    'offered_qos_profiles': [QOS],          # version 9: a sequence of QoS maps, not a string
    'type_description_hash': STR,           # version >= 7
}
TOPIC_INFORMATION = {'topic_metadata': TOPIC_METADATA, 'message_count': U64}
FILE_INFORMATION = {'path': STR, 'starting_time': TIME_POINT, 'duration': NANOSECONDS,
                    'message_count': U64}
#: BagMetadata, version 9: every key below is read by the decoder (none is optional there)
BAG_METADATA = {
    'version': I32,
    'storage_identifier': STR,
    'duration': NANOSECONDS,
    'starting_time': TIME_POINT,
    'message_count': U64,
    'topics_with_message_count': [TOPIC_INFORMATION],
    'compression_format': STR,              # version >= 3
    'compression_mode': STR,                # version >= 3
    'relative_file_paths': [STR],
    'files': [FILE_INFORMATION],            # version >= 5
    'custom_data': {STR: STR},              # version >= 6: a map of string to string
    'ros_distro': STR,                      # version >= 8
}


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _check(value, schema, where, out):
    if schema == U64:
        if not (_is_int(value) and 0 <= value < 2 ** 64):
            out.append(f'{where}: {value!r} is not a uint64')
    elif schema == I32:
        if not (_is_int(value) and -2 ** 31 <= value < 2 ** 31):
            out.append(f'{where}: {value!r} is not an int')
    elif schema == STR:
        # a scalar: yaml-cpp reads a number as its text too, but rosbag2 writes strings
        if not isinstance(value, str):
            out.append(f'{where}: {type(value).__name__} {value!r} is not a string scalar')
    elif schema == BOOL:
        if not isinstance(value, bool):
            out.append(f'{where}: {value!r} is not a bool')
    elif isinstance(schema, list):
        if not isinstance(value, list):
            out.append(f'{where}: {type(value).__name__} is not a sequence')
            return
        for i, v in enumerate(value):
            _check(v, schema[0], f'{where}[{i}]', out)
    elif isinstance(schema, dict) and set(schema) == {STR}:
        if not isinstance(value, dict):
            out.append(f'{where}: {type(value).__name__} is not a map')
            return
        for k, v in value.items():
            _check(k, STR, f'{where} key', out)
            _check(v, STR, f'{where}[{k!r}]', out)
    elif isinstance(schema, dict):
        if not isinstance(value, dict):
            out.append(f'{where}: {type(value).__name__} is not a map')
            return
        for key, sub in schema.items():
            if key not in value:
                out.append(f'{where}: missing key {key!r}')
            else:
                _check(value[key], sub, f'{where}.{key}', out)
        if schema is QOS:
            for key, names in POLICIES.items():
                if isinstance(value.get(key), str) and value[key] not in names:
                    out.append(f'{where}.{key}: {value[key]!r} is not one of {sorted(names)}')
    else:  # pragma: no cover - a schema typo
        raise AssertionError(f'bad schema at {where}: {schema!r}')


def check_bag_metadata(meta) -> list:
    """Problems of a BagMetadata mapping against the v9 schema ([] when rosbag2 decodes it)."""
    out = []
    _check(meta, BAG_METADATA, 'BagMetadata', out)
    if isinstance(meta, dict) and meta.get('version') != 9:
        out.append(f"BagMetadata.version: {meta.get('version')!r}, expected 9")
    if not out:
        paths = meta['relative_file_paths']
        if [f['path'] for f in meta['files']] != paths:
            out.append('BagMetadata.files paths differ from relative_file_paths')
        if sum(t['message_count'] for t in meta['topics_with_message_count']) \
                != meta['message_count']:
            out.append('BagMetadata: topic message counts do not add up to message_count')
    return out


def check_qos_sequence(text: str, where='offered_qos_profiles') -> list:
    """Problems of a channel's ``offered_qos_profiles`` string (a YAML sequence of QoS maps)."""
    out = []
    _check(yaml.safe_load(text), [QOS], where, out)
    return out


def check_serialized_metadata(text: str) -> list:
    """Problems of the MCAP ``rosbag2`` record's ``serialized_metadata`` text."""
    return check_bag_metadata(yaml.safe_load(text))


def check_metadata_file(path) -> list:
    """Problems of a rosbag2 directory's ``metadata.yaml``."""
    with open(path, encoding='utf-8') as f:
        doc = yaml.safe_load(f)
    if not isinstance(doc, dict) or 'rosbag2_bagfile_information' not in doc:
        return [f'{path}: no rosbag2_bagfile_information key']
    return check_bag_metadata(doc['rosbag2_bagfile_information'])
