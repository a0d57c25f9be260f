// A model of how rosbag2 0.26 (ROS 2 Jazzy) decodes bag metadata, with the same library
// (yaml-cpp) and the same conversions: the fields and the `as<T>()` calls follow rosbag2's
// rosbag2_storage/include/rosbag2_storage/yaml.hpp and src/rosbag2_storage/qos.cpp (tag
// 0.26.5), read and re-written here (not copied). Used by test/test_bag_rosbag2.py.
//
//   rosbag2_decode record FILE   FILE holds a `serialized_metadata` (the MCAP `rosbag2` record)
//   rosbag2_decode file FILE     FILE is a directory bag's metadata.yaml
//   rosbag2_decode qos FILE      FILE holds a channel's `offered_qos_profiles` string
//
// Exit 0 and a one-line summary when rosbag2 would decode it; exit 1 and yaml-cpp's exception
// (e.g. "bad conversion", what `ros2 bag info` then reports) when it would throw.
#include <yaml-cpp/yaml.h>

#include <cstdint>
#include <fstream>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace
{

// rmw_time_t: {sec, nsec}, both read as uint64
void read_time(const YAML::Node & node)
{
  node["sec"].as<std::uint64_t>();
  node["nsec"].as<std::uint64_t>();
}

// one QoS profile; the format (v8 integers or v9 strings) is told by `history`
void read_qos(const YAML::Node & node)
{
  int history = -1;
  bool integers = YAML::convert<int>::decode(node["history"], history) &&
    history >= 0 && history <= 3;
  std::string history_name;
  if (!integers) {
    history_name = node["history"].as<std::string>();
  }
  if (integers) {
    node["reliability"].as<int>();
    node["durability"].as<int>();
    node["liveliness"].as<int>();
  } else {
    node["reliability"].as<std::string>();
    node["durability"].as<std::string>();
    node["liveliness"].as<std::string>();
  }
  if ((integers && history == 1) || (!integers && history_name == "keep_last")) {
    node["depth"].as<int>();
  }
  read_time(node["deadline"]);
  read_time(node["lifespan"]);
  read_time(node["liveliness_lease_duration"]);
  node["avoid_ros_namespace_conventions"].as<bool>();
}

std::size_t read_qos_sequence(const YAML::Node & node)
{
  if (!node.IsDefined() || !node.IsSequence()) {
    throw YAML::TypedBadConversion<std::vector<int>>(node.Mark());
  }
  for (const auto & q : node) {
    read_qos(q);
  }
  return node.size();
}

std::string read_bag_metadata(const YAML::Node & node)
{
  const int version = node["version"].as<int>();
  node["storage_identifier"].as<std::string>();
  node["duration"]["nanoseconds"].as<std::uint64_t>();
  node["starting_time"]["nanoseconds_since_epoch"].as<std::uint64_t>();
  const auto count = node["message_count"].as<std::uint64_t>();
  const YAML::Node topics = node["topics_with_message_count"];
  if (!topics.IsDefined() || !topics.IsSequence()) {
    throw YAML::TypedBadConversion<std::vector<int>>(topics.Mark());
  }
  std::size_t profiles = 0;
  for (const auto & info : topics) {
    const YAML::Node tm = info["topic_metadata"];
    if (!tm.IsDefined()) {
      throw YAML::TypedBadConversion<std::string>(tm.Mark());
    }
    tm["name"].as<std::string>();
    tm["type"].as<std::string>();
    tm["serialization_format"].as<std::string>();
    if (version >= 9) {
      profiles += read_qos_sequence(tm["offered_qos_profiles"]);
    } else if (version >= 4) {
      profiles += read_qos_sequence(YAML::Load(tm["offered_qos_profiles"].as<std::string>()));
    }
    if (version >= 7) {
      tm["type_description_hash"].as<std::string>();
    }
    info["message_count"].as<std::uint64_t>();
  }
  const auto paths = node["relative_file_paths"].as<std::vector<std::string>>();
  if (version >= 3) {
    node["compression_format"].as<std::string>();
    node["compression_mode"].as<std::string>();
  }
  std::size_t files = 0;
  if (version >= 5) {
    const YAML::Node fs = node["files"];
    if (!fs.IsDefined() || !fs.IsSequence()) {
      throw YAML::TypedBadConversion<std::vector<int>>(fs.Mark());
    }
    for (const auto & f : fs) {
      f["path"].as<std::string>();
      f["starting_time"]["nanoseconds_since_epoch"].as<std::uint64_t>();
      f["duration"]["nanoseconds"].as<std::uint64_t>();
      f["message_count"].as<std::uint64_t>();
      ++files;
    }
  }
  if (version >= 6) {
    const YAML::Node custom = node["custom_data"];
    if (!custom.IsDefined()) {
      throw YAML::TypedBadConversion<std::string>(custom.Mark());
    }
    for (auto it = custom.begin(); it != custom.end(); ++it) {
      it->first.as<std::string>();
      it->second.as<std::string>();
    }
  }
  if (version >= 8) {
    node["ros_distro"].as<std::string>();
  }
  std::ostringstream out;
  out << "version " << version << ", " << count << " messages, " << topics.size()
      << " topics, " << profiles << " QoS profiles, " << paths.size() << " paths, " << files
      << " files";
  return out.str();
}

}  // namespace

int main(int argc, char ** argv)
{
  if (argc != 3) {
    std::cerr << "usage: rosbag2_decode record|file|qos FILE\n";
    return 2;
  }
  const std::string what = argv[1];
  try {
    std::ifstream in(argv[2]);
    std::stringstream text;
    text << in.rdbuf();
    const YAML::Node doc = YAML::Load(text.str());
    if (what == "record") {
      std::cout << read_bag_metadata(doc) << "\n";
    } else if (what == "file") {
      std::cout << read_bag_metadata(doc["rosbag2_bagfile_information"]) << "\n";
    } else if (what == "qos") {
      std::cout << read_qos_sequence(doc) << " QoS profiles\n";
    } else {
      std::cerr << "unknown mode " << what << "\n";
      return 2;
    }
  } catch (const YAML::Exception & e) {
    std::cout << "yaml-cpp: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
