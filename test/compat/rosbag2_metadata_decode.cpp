// Decodes rosbag2 bag metadata with yaml-cpp the way rosbag2_storage does on Jazzy and
// Kilted/Rolling (convert<BagMetadata>::decode in rosbag2_storage/yaml.hpp, QoS in qos.cpp):
// the same keys read with the same yaml-cpp types, in the same order. Written for this
// package's tests; it is not rosbag2 code.
//
//   rosbag2_metadata_decode FILE [--wrapped]
// FILE holds either an MCAP record's serialized_metadata (the bare mapping, read as rosbag2's
// MCAP plugin does) or, with --wrapped, a metadata.yaml (read under
// rosbag2_bagfile_information, as rosbag2's MetadataIo does). Prints "OK ..." and exits 0, or
// prints yaml-cpp's exception text and exits 1.
#include <cstdint>
#include <iostream>
#include <string>
#include <vector>

#include "yaml-cpp/yaml.h"

namespace {

void read_time(const YAML::Node & n) {
  (void)n["sec"].as<uint64_t>();
  (void)n["nsec"].as<uint64_t>();
}

bool is_int(const YAML::Node & n, int & out) {
  try { out = n.as<int>(); return true; } catch (const YAML::Exception &) { return false; }
}

void read_qos(const YAML::Node & q) {
  int history = -1;
  if (is_int(q["history"], history)) {  // v8 spelling: integers
    (void)q["reliability"].as<int>();
    (void)q["durability"].as<int>();
    (void)q["liveliness"].as<int>();
  } else {
    (void)q["history"].as<std::string>();
    (void)q["reliability"].as<std::string>();
    (void)q["durability"].as<std::string>();
    (void)q["liveliness"].as<std::string>();
  }
  (void)q["depth"].as<int>();
  read_time(q["deadline"]);
  read_time(q["lifespan"]);
  read_time(q["liveliness_lease_duration"]);
  (void)q["avoid_ros_namespace_conventions"].as<bool>();
}

}  // namespace

int main(int argc, char ** argv) {
  if (argc < 2) {
    std::cerr << "usage: rosbag2_metadata_decode FILE [--wrapped]\n";
    return 2;
  }
  try {
    const YAML::Node root = YAML::LoadFile(argv[1]);
    const YAML::Node node = (argc > 2 && std::string(argv[2]) == "--wrapped")
      ? root["rosbag2_bagfile_information"] : root;
    const int version = node["version"].as<int>();
    (void)node["storage_identifier"].as<std::string>();
    (void)node["duration"]["nanoseconds"].as<uint64_t>();
    (void)node["starting_time"]["nanoseconds_since_epoch"].as<uint64_t>();
    (void)node["message_count"].as<uint64_t>();
    const YAML::Node topics = node["topics_with_message_count"];
    if (!topics.IsSequence()) {
      throw YAML::Exception(YAML::Mark::null_mark(), "topics_with_message_count is not a sequence");
    }
    size_t n_topics = 0;
    for (const auto & t : topics) {
      const YAML::Node tm = t["topic_metadata"];
      (void)tm["name"].as<std::string>();
      (void)tm["type"].as<std::string>();
      (void)tm["serialization_format"].as<std::string>();
      if (version >= 9) {
        const YAML::Node profiles = tm["offered_qos_profiles"];
        if (!profiles.IsSequence()) {
          throw YAML::Exception(YAML::Mark::null_mark(), "offered_qos_profiles is not a sequence");
        }
        for (const auto & q : profiles) {
          read_qos(q);
        }
      } else {
        const std::string text = tm["offered_qos_profiles"].as<std::string>();
        if (!text.empty()) {
          for (const auto & q : YAML::Load(text)) {
            read_qos(q);
          }
        }
      }
      (void)tm["type_description_hash"].as<std::string>();
      (void)t["message_count"].as<uint64_t>();
      ++n_topics;
    }
    (void)node["relative_file_paths"].as<std::vector<std::string>>();
    (void)node["compression_format"].as<std::string>();
    (void)node["compression_mode"].as<std::string>();
    for (const auto & f : node["files"]) {
      (void)f["path"].as<std::string>();
      (void)f["starting_time"]["nanoseconds_since_epoch"].as<uint64_t>();
      (void)f["duration"]["nanoseconds"].as<uint64_t>();
      (void)f["message_count"].as<uint64_t>();
    }
    size_t n_custom = 0;
    const YAML::Node custom = node["custom_data"];
    for (YAML::const_iterator it = custom.begin(); it != custom.end(); ++it) {
      (void)it->first.as<std::string>();
      (void)it->second.as<std::string>();
      ++n_custom;
    }
    const std::string distro = node["ros_distro"].as<std::string>();
    std::cout << "OK version=" << version << " topics=" << n_topics << " custom_data=" << n_custom
              << " ros_distro=" << distro << "\n";
    return 0;
  } catch (const YAML::Exception & e) {
    std::cout << e.what() << "\n";
    return 1;
  }
}
