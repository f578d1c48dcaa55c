// Read a rosbag2 metadata.yaml with yaml-cpp the way rosbag2_storage (Jazzy) does.
//
// Written for beam_observer's tests (test_bag.py::test_metadata_parses_as_rosbag2_reads_it):
// the keys and conversions are those of rosbag2_storage/yaml.hpp and qos.cpp on the jazzy
// branch (YAML::convert<BagMetadata>::decode and what it calls), read again here with
// the same yaml-cpp calls (as<int>, as<uint64_t>, as<std::string>, sequences, maps), so
// that a field of the wrong YAML type or a scalar yaml-cpp parses differently from PyYAML
// throws as it would in `ros2 bag info`.  Not rosbag2 itself: no storage plugin, no rclcpp.
//
// Usage: rosbag2_yaml_check FILE [--bare]
//   FILE    metadata.yaml (or, with --bare, the serialized_metadata of an MCAP file's
//           "rosbag2" metadata record, which has no rosbag2_bagfile_information key)
// Prints one summary line per topic and exits 0, or prints the yaml-cpp error and exits 1.

#include <yaml-cpp/yaml.h>

#include <cstdint>
#include <iostream>
#include <string>
#include <vector>

namespace
{

void check_time(const YAML::Node & t, const char * what)
{
  if (!t["sec"] || !t["nsec"]) {
    throw std::runtime_error(std::string(what) + ": no sec/nsec");
  }
  t["sec"].as<uint64_t>();
  t["nsec"].as<uint64_t>();
}

// version 8: offered_qos_profiles is a YAML string holding a sequence of QoS maps with
// the rmw enums as integers (history 0..3 marks the numeric form)
void check_qos_string(const std::string & text)
{
  if (text.empty()) {
    return;
  }
  YAML::Node list = YAML::Load(text);
  if (!list.IsSequence()) {
    throw std::runtime_error("offered_qos_profiles: not a sequence");
  }
  for (const auto & qos : list) {
    int history = qos["history"].as<int>();
    if (history < 0 || history > 3) {
      throw std::runtime_error("offered_qos_profiles: history not an rmw enum value");
    }
    qos["reliability"].as<int>();
    qos["durability"].as<int>();
    qos["liveliness"].as<int>();
    if (history == 1) {
      qos["depth"].as<int>();
    }
    check_time(qos["deadline"], "deadline");
    check_time(qos["lifespan"], "lifespan");
    check_time(qos["liveliness_lease_duration"], "liveliness_lease_duration");
    qos["avoid_ros_namespace_conventions"].as<bool>();
  }
}

}  // namespace

int main(int argc, char ** argv)
{
  if (argc < 2) {
    std::cerr << "usage: rosbag2_yaml_check FILE [--bare]\n";
    return 2;
  }
  try {
    YAML::Node root = YAML::LoadFile(argv[1]);
    YAML::Node info = (argc > 2 && std::string(argv[2]) == "--bare") ?
      root : root["rosbag2_bagfile_information"];
    int version = info["version"].as<int>();
    std::string storage = info["storage_identifier"].as<std::string>();
    uint64_t duration = info["duration"]["nanoseconds"].as<uint64_t>();
    uint64_t start = info["starting_time"]["nanoseconds_since_epoch"].as<uint64_t>();
    uint64_t count = info["message_count"].as<uint64_t>();
    YAML::Node topics = info["topics_with_message_count"];
    if (!topics.IsSequence()) {
      throw std::runtime_error("topics_with_message_count: not a sequence");
    }
    uint64_t topic_total = 0;
    for (const auto & t : topics) {
      YAML::Node meta = t["topic_metadata"];
      std::string name = meta["name"].as<std::string>();
      std::string type = meta["type"].as<std::string>();
      std::string format = meta["serialization_format"].as<std::string>();
      if (version >= 9) {
        if (!meta["offered_qos_profiles"].IsSequence()) {
          throw std::runtime_error("offered_qos_profiles: not a sequence (version 9)");
        }
      } else if (version >= 4) {
        check_qos_string(meta["offered_qos_profiles"].as<std::string>());
      }
      std::string hash = version >= 7 ? meta["type_description_hash"].as<std::string>() : "";
      uint64_t n = t["message_count"].as<uint64_t>();
      topic_total += n;
      std::cout << "topic " << name << " | " << type << " | " << format << " | " << n
                << " | " << hash << "\n";
    }
    std::vector<std::string> paths = info["relative_file_paths"].as<std::vector<std::string>>();
    if (version >= 3) {
      info["compression_format"].as<std::string>();
      info["compression_mode"].as<std::string>();
    }
    if (version >= 5) {
      YAML::Node files = info["files"];
      if (!files.IsSequence()) {
        throw std::runtime_error("files: not a sequence");
      }
      for (const auto & f : files) {
        f["path"].as<std::string>();
        f["starting_time"]["nanoseconds_since_epoch"].as<uint64_t>();
        f["duration"]["nanoseconds"].as<uint64_t>();
        f["message_count"].as<uint64_t>();
      }
    }
    size_t custom = 0;
    if (version >= 6) {
      for (auto it = info["custom_data"].begin(); it != info["custom_data"].end(); ++it) {
        it->first.as<std::string>();
        it->second.as<std::string>();
        ++custom;
      }
    }
    std::string distro = version >= 8 ? info["ros_distro"].as<std::string>() : "";
    std::cout << "bag version " << version << " | " << storage << " | " << paths.size()
              << " files | " << count << " messages (" << topic_total << " in topics) | "
              << duration << " ns from " << start << " | custom_data " << custom
              << " | ros_distro " << distro << "\n";
  } catch (const std::exception & err) {
    std::cout << "error: " << err.what() << "\n";
    return 1;
  }
  return 0;
}
