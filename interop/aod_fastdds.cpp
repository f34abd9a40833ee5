// aod_fastdds: a plain Fast DDS 2.x participant that speaks the bilinear_aod graph's topics.
//
// It checks the Cyclone DDS runner against a second DDS implementation, the one ROS 2 Jazzy
// uses by default (rmw_fastrtps_cpp). The types come from fastddsgen, run at build time on the
// IDL that bilinear_aod.graph.idl generates from the .msg files; nothing here declares them.
//
//   aod_fastdds sub [--topics image,next_view,...] [--count N] [--timeout S]
//       Subscribe and print one JSON line per sample, {"topic", "type", "msg": {fields}}
//       (image data as data_size and data_crc32, zlib's CRC-32), plus {"event": ...} lines
//       for ready, matched and done.
//   aod_fastdds pub-view-request --scene S --index I [--episode E] [--step K] [--count N]
//       Publish ViewRequest samples on <namespace>/view_request once a reader has matched.
//
// Common options: --domain D (default ROS_DOMAIN_ID or 0), --namespace /aod, --localhost
// (also implied by ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST): UDPv4 on 127.0.0.1 only, with
// unicast discovery of participant indices 0..31 there, like the Bus's LOCALHOST mode.
// QoS is ROS 2's default: RELIABLE, VOLATILE, KEEP_LAST 10.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <iostream>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <vector>

#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/publisher/DataWriter.hpp>
#include <fastdds/dds/publisher/DataWriterListener.hpp>
#include <fastdds/dds/publisher/Publisher.hpp>
#include <fastdds/dds/publisher/qos/DataWriterQos.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/DataReaderListener.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/subscriber/qos/DataReaderQos.hpp>
#include <fastdds/dds/topic/Topic.hpp>
#include <fastdds/dds/topic/TypeSupport.hpp>
#include <fastdds/rtps/transport/UDPv4TransportDescriptor.h>
#include <fastrtps/utils/IPLocator.h>

#include "aod_types.h"
#include "aod_typesPubSubTypes.h"

namespace fdds = eprosima::fastdds::dds;
namespace msgs = bilinear_aod_interfaces::msg::dds_;

namespace
{

// ---- JSON output: one object per line, written under a lock by any listener thread ----

std::mutex g_out_mutex;

std::string quote(const std::string & s)
{
  std::ostringstream out;
  out << '"';
  for (unsigned char c : s) {
    switch (c) {
      case '"': out << "\\\""; break;
      case '\\': out << "\\\\"; break;
      case '\n': out << "\\n"; break;
      case '\r': out << "\\r"; break;
      case '\t': out << "\\t"; break;
      default:
        if (c < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof(buf), "\\u%04x", c);
          out << buf;
        } else {
          out << c;
        }
    }
  }
  out << '"';
  return out.str();
}

std::string num(double v)
{
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.9g", v);  // 9 digits round-trip a float32
  return buf;
}

class Json
{
public:
  Json & raw(const std::string & key, const std::string & value)
  {
    parts_.push_back(quote(key) + ": " + value);
    return *this;
  }
  Json & str(const std::string & key, const std::string & value) {return raw(key, quote(value));}
  Json & uint(const std::string & key, uint64_t value) {return raw(key, std::to_string(value));}
  Json & sint(const std::string & key, int64_t value) {return raw(key, std::to_string(value));}
  Json & real(const std::string & key, double value) {return raw(key, num(value));}
  Json & boolean(const std::string & key, bool value) {return raw(key, value ? "true" : "false");}

  template<typename T, typename F>
  Json & list(const std::string & key, const std::vector<T> & values, F format)
  {
    std::string out = "[";
    for (size_t i = 0; i < values.size(); ++i) {
      out += (i ? ", " : "") + format(values[i]);
    }
    return raw(key, out + "]");
  }

  std::string text() const
  {
    std::string out = "{";
    for (size_t i = 0; i < parts_.size(); ++i) {
      out += (i ? ", " : "") + parts_[i];
    }
    return out + "}";
  }

  void emit() const
  {
    std::lock_guard<std::mutex> lock(g_out_mutex);
    std::cout << text() << std::endl;  // endl flushes: the test reads lines as they come
  }

private:
  std::vector<std::string> parts_;
};

uint32_t crc32(const uint8_t * data, size_t size)
{
  // zlib's CRC-32 (reflected polynomial 0xEDB88320), so Python checks it with zlib.crc32.
  static uint32_t table[256];
  static bool ready = false;
  if (!ready) {
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) {
        c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      }
      table[i] = c;
    }
    ready = true;
  }
  uint32_t crc = 0xFFFFFFFFu;
  for (size_t i = 0; i < size; ++i) {
    crc = table[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
  }
  return crc ^ 0xFFFFFFFFu;
}

// ---- the graph's messages as JSON ----

void header(Json & j, const std_msgs::msg::dds_::Header_ & h)
{
  j.raw(
    "stamp", Json().sint("sec", h.stamp().sec()).uint("nanosec", h.stamp().nanosec()).text());
  j.str("frame_id", h.frame_id());
}

auto as_uint = [](auto v) {return std::to_string(static_cast<uint64_t>(v));};
auto as_real = [](auto v) {return num(v);};
auto as_bool = [](bool v) {return std::string(v ? "true" : "false");};

void fields(Json & j, const sensor_msgs::msg::dds_::Image_ & m)
{
  header(j, m.header());
  j.uint("height", m.height()).uint("width", m.width()).str("encoding", m.encoding());
  j.uint("is_bigendian", m.is_bigendian()).uint("step", m.step());
  j.uint("data_size", m.data().size()).uint("data_crc32", crc32(m.data().data(), m.data().size()));
}

void fields(Json & j, const msgs::ViewRequest_ & m)
{
  header(j, m.header());
  j.str("episode_id", m.episode_id()).uint("step", m.step()).str("scene_id", m.scene_id());
  j.uint("index", m.index());
}

void fields(Json & j, const msgs::NextView_ & m)
{
  header(j, m.header());
  j.str("episode_id", m.episode_id()).uint("step", m.step()).str("scene_id", m.scene_id());
  j.uint("current_index", m.current_index()).uint("action_id", m.action_id());
  j.uint("direction", m.direction()).uint("step_size", m.step_size());
  j.uint("requested_index", m.requested_index()).list("q_values", m.q_values(), as_real);
}

void fields(Json & j, const msgs::Viewpoint_ & m)
{
  header(j, m.header());
  j.str("episode_id", m.episode_id()).uint("step", m.step()).str("scene_id", m.scene_id());
  j.uint("index", m.index()).real("elevation_deg", m.elevation_deg());
  j.real("azimuth_deg", m.azimuth_deg()).uint("image_id", m.image_id());
}

void fields(Json & j, const msgs::Detection_ & m)
{
  header(j, m.header());
  j.str("episode_id", m.episode_id()).uint("step", m.step()).str("scene_id", m.scene_id());
  j.uint("view_index", m.view_index()).list("object_ids", m.object_ids(), as_uint);
  j.list("scores", m.scores(), as_real).list("identified", m.identified(), as_bool);
  j.list(
    "boxes", m.boxes(), [](const msgs::OrientedBox_ & b) {
      return "[" + num(b.center_x()) + ", " + num(b.center_y()) + ", " + num(b.width()) + ", " +
      num(b.height()) + ", " + num(b.angle_deg()) + "]";
    });
  j.real("threshold", m.threshold());
}

void fields(Json & j, const msgs::EpisodeEvent_ & m)
{
  header(j, m.header());
  j.str("episode_id", m.episode_id()).uint("event", m.event()).str("scene_id", m.scene_id());
  j.list("target_ids", m.target_ids(), as_uint).uint("step", m.step());
  j.uint("view_index", m.view_index()).uint("action_id", m.action_id());
  j.real("reward", m.reward()).list("identified", m.identified(), as_bool);
  j.boolean("success", m.success()).uint("path_length", m.path_length());
  j.str("policy", m.policy()).str("message", m.message());
}

// ---- options ----

struct Options
{
  std::string mode;
  int domain = 0;
  std::string ns = "/aod";
  bool localhost = false;
  std::vector<std::string> topics = {
    "view_request", "next_view", "image", "viewpoint", "detection", "episode"};
  long count = 0;  // 0: no limit
  double timeout = 30.0;
  double wait_match = 10.0;
  bool go_on_stdin = false;  // after matching, publish only once a line arrives on stdin
  std::string scene = "000001";
  std::string episode;
  uint32_t step = 0;
  uint16_t index = 0;
  std::string frame_id = "fastdds";
};

std::vector<std::string> split(const std::string & s, char sep)
{
  std::vector<std::string> out;
  std::stringstream in(s);
  std::string item;
  while (std::getline(in, item, sep)) {
    if (!item.empty()) {
      out.push_back(item);
    }
  }
  return out;
}

[[noreturn]] void usage(const std::string & error)
{
  std::cerr << "aod_fastdds: " << error << "\n"
    "usage: aod_fastdds sub [--topics a,b] [--count N] [--timeout S] [common]\n"
    "       aod_fastdds pub-view-request --scene S --index I [--episode E] [--step K]\n"
    "                   [--count N] [--wait-match S] [--frame-id F] [--go-on-stdin] [common]\n"
    "common: [--domain D] [--namespace /aod] [--localhost]\n";
  std::exit(2);
}

Options parse(int argc, char ** argv)
{
  Options o;
  if (const char * d = std::getenv("ROS_DOMAIN_ID"); d && *d) {
    o.domain = std::atoi(d);
  }
  if (const char * r = std::getenv("ROS_AUTOMATIC_DISCOVERY_RANGE"); r && std::string(r) ==
    "LOCALHOST")
  {
    o.localhost = true;
  }
  if (argc < 2) {
    usage("no mode given");
  }
  o.mode = argv[1];
  if (o.mode != "sub" && o.mode != "pub-view-request") {
    usage("unknown mode " + o.mode);
  }
  for (int i = 2; i < argc; ++i) {
    std::string a = argv[i];
    auto value = [&]() -> std::string {
        if (i + 1 >= argc) {
          usage(a + " needs a value");
        }
        return argv[++i];
      };
    if (a == "--domain") {
      o.domain = std::stoi(value());
    } else if (a == "--namespace") {
      o.ns = value();
    } else if (a == "--localhost") {
      o.localhost = true;
    } else if (a == "--topics") {
      o.topics = split(value(), ',');
    } else if (a == "--count") {
      o.count = std::stol(value());
    } else if (a == "--timeout") {
      o.timeout = std::stod(value());
    } else if (a == "--wait-match") {
      o.wait_match = std::stod(value());
    } else if (a == "--go-on-stdin") {
      o.go_on_stdin = true;
    } else if (a == "--scene") {
      o.scene = value();
    } else if (a == "--episode") {
      o.episode = value();
    } else if (a == "--step") {
      o.step = static_cast<uint32_t>(std::stoul(value()));
    } else if (a == "--index") {
      o.index = static_cast<uint16_t>(std::stoul(value()));
    } else if (a == "--frame-id") {
      o.frame_id = value();
    } else {
      usage("unknown option " + a);
    }
  }
  if (o.ns.empty() || o.ns[0] != '/') {
    usage("--namespace must start with /");
  }
  if (o.ns.size() > 1 && o.ns.back() == '/') {
    o.ns.pop_back();
  }
  return o;
}

std::string ros_name(const Options & o, const std::string & topic)
{
  return (o.ns == "/" ? "" : o.ns) + "/" + topic;
}

// ---- DDS ----

fdds::DomainParticipant * make_participant(const Options & o)
{
  fdds::DomainParticipantQos qos = fdds::PARTICIPANT_QOS_DEFAULT;
  qos.name("aod_fastdds");
  if (o.localhost) {
    auto udp = std::make_shared<eprosima::fastdds::rtps::UDPv4TransportDescriptor>();
    udp->interfaceWhiteList.push_back("127.0.0.1");
    udp->maxInitialPeersRange = 32;  // Cyclone's MaxAutoParticipantIndex in LOCALHOST mode
    qos.transport().use_builtin_transports = false;
    qos.transport().user_transports.push_back(udp);
    eprosima::fastrtps::rtps::Locator_t peer;
    eprosima::fastrtps::rtps::IPLocator::setIPv4(peer, 127, 0, 0, 1);
    qos.wire_protocol().builtin.initialPeersList.push_back(peer);
    eprosima::fastrtps::rtps::Locator_t unicast;
    eprosima::fastrtps::rtps::IPLocator::setIPv4(unicast, 127, 0, 0, 1);
    qos.wire_protocol().builtin.metatrafficUnicastLocatorList.push_back(unicast);
    qos.wire_protocol().default_unicast_locator_list.push_back(unicast);
  }
  return fdds::DomainParticipantFactory::get_instance()->create_participant(o.domain, qos);
}

template<typename QosT>
void ros_default_qos(QosT & qos)
{
  qos.reliability().kind = fdds::RELIABLE_RELIABILITY_QOS;
  qos.durability().kind = fdds::VOLATILE_DURABILITY_QOS;
  qos.history().kind = fdds::KEEP_LAST_HISTORY_QOS;
  qos.history().depth = 10;
  // Unbounded types (images): allocate per sample size, as rmw_fastrtps_cpp does.
  qos.endpoint().history_memory_policy =
    eprosima::fastrtps::rtps::DYNAMIC_REUSABLE_MEMORY_MODE;
}

struct Done
{
  std::mutex mutex;
  std::condition_variable cv;
  std::atomic<long> received{0};
  long limit = 0;
  bool matched = false;

  void sample()
  {
    long n = ++received;
    if (limit > 0 && n >= limit) {
      std::lock_guard<std::mutex> lock(mutex);
      cv.notify_all();
    }
  }
};

class ReaderBase : public fdds::DataReaderListener
{
public:
  ReaderBase(std::string topic, std::string type, Done & done)
  : topic_(std::move(topic)), type_(std::move(type)), done_(done) {}

  void on_subscription_matched(
    fdds::DataReader *, const fdds::SubscriptionMatchedStatus & status) override
  {
    Json().str("event", "matched").str("topic", topic_).sint("current", status.current_count)
    .emit();
  }

  virtual fdds::TypeSupport type_support() = 0;

  const std::string topic_;
  const std::string type_;

protected:
  Done & done_;
};

template<typename Msg, typename PubSub>
class Reader : public ReaderBase
{
public:
  using ReaderBase::ReaderBase;

  fdds::TypeSupport type_support() override {return fdds::TypeSupport(new PubSub());}

  void on_data_available(fdds::DataReader * reader) override
  {
    Msg msg;
    fdds::SampleInfo info;
    while (reader->take_next_sample(&msg, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) {
        continue;
      }
      Json m;
      fields(m, msg);
      Json().str("topic", topic_).str("type", type_).raw("msg", m.text()).emit();
      done_.sample();
    }
  }
};

int run_sub(const Options & o)
{
  using Factory = std::function<std::unique_ptr<ReaderBase>(const std::string &, Done &)>;
  const std::map<std::string, std::pair<std::string, Factory>> known = {
    {"image", {"sensor_msgs/msg/Image", [](const std::string & t, Done & d) {
        return std::unique_ptr<ReaderBase>(
          new Reader<sensor_msgs::msg::dds_::Image_, sensor_msgs::msg::dds_::Image_PubSubType>(
            t, "sensor_msgs/msg/Image", d));
      }}},
    {"view_request", {"bilinear_aod_interfaces/msg/ViewRequest",
        [](const std::string & t, Done & d) {
          return std::unique_ptr<ReaderBase>(
            new Reader<msgs::ViewRequest_, msgs::ViewRequest_PubSubType>(
              t, "bilinear_aod_interfaces/msg/ViewRequest", d));
        }}},
    {"next_view", {"bilinear_aod_interfaces/msg/NextView", [](const std::string & t, Done & d) {
        return std::unique_ptr<ReaderBase>(
          new Reader<msgs::NextView_, msgs::NextView_PubSubType>(
            t, "bilinear_aod_interfaces/msg/NextView", d));
      }}},
    {"viewpoint", {"bilinear_aod_interfaces/msg/Viewpoint", [](const std::string & t, Done & d) {
        return std::unique_ptr<ReaderBase>(
          new Reader<msgs::Viewpoint_, msgs::Viewpoint_PubSubType>(
            t, "bilinear_aod_interfaces/msg/Viewpoint", d));
      }}},
    {"detection", {"bilinear_aod_interfaces/msg/Detection", [](const std::string & t, Done & d) {
        return std::unique_ptr<ReaderBase>(
          new Reader<msgs::Detection_, msgs::Detection_PubSubType>(
            t, "bilinear_aod_interfaces/msg/Detection", d));
      }}},
    {"episode", {"bilinear_aod_interfaces/msg/EpisodeEvent",
        [](const std::string & t, Done & d) {
          return std::unique_ptr<ReaderBase>(
            new Reader<msgs::EpisodeEvent_, msgs::EpisodeEvent_PubSubType>(
              t, "bilinear_aod_interfaces/msg/EpisodeEvent", d));
        }}},
  };

  Done done;
  done.limit = o.count;
  fdds::DomainParticipant * participant = make_participant(o);
  if (participant == nullptr) {
    std::cerr << "aod_fastdds: cannot create a participant on domain " << o.domain << "\n";
    return 1;
  }
  fdds::Subscriber * subscriber = participant->create_subscriber(fdds::SUBSCRIBER_QOS_DEFAULT);
  std::vector<std::unique_ptr<ReaderBase>> listeners;
  std::vector<std::string> names;
  for (const auto & t : o.topics) {
    auto it = known.find(t);
    if (it == known.end()) {
      std::cerr << "aod_fastdds: unknown topic " << t << "\n";
      return 2;
    }
    auto listener = it->second.second(ros_name(o, t), done);
    fdds::TypeSupport type = listener->type_support();
    type.register_type(participant);
    fdds::Topic * topic = participant->create_topic(
      "rt" + ros_name(o, t), type.get_type_name(), fdds::TOPIC_QOS_DEFAULT);
    fdds::DataReaderQos qos = fdds::DATAREADER_QOS_DEFAULT;
    ros_default_qos(qos);
    if (topic == nullptr || subscriber->create_datareader(topic, qos, listener.get()) == nullptr) {
      std::cerr << "aod_fastdds: cannot subscribe to rt" << ros_name(o, t) << "\n";
      return 1;
    }
    names.push_back(quote(ros_name(o, t)));
    listeners.push_back(std::move(listener));
  }
  Json().str("event", "ready").str("mode", "sub").sint("domain", o.domain)
  .list("topics", names, [](const std::string & s) {return s;}).emit();

  {
    std::unique_lock<std::mutex> lock(done.mutex);
    done.cv.wait_for(
      lock, std::chrono::duration<double>(o.timeout),
      [&] {return done.limit > 0 && done.received >= done.limit;});
  }
  long received = done.received;
  participant->delete_contained_entities();
  fdds::DomainParticipantFactory::get_instance()->delete_participant(participant);
  Json().str("event", "done").sint("received", received).emit();
  return 0;
}

class WriterListener : public fdds::DataWriterListener
{
public:
  explicit WriterListener(Done & done)
  : done_(done) {}

  void on_publication_matched(
    fdds::DataWriter *, const fdds::PublicationMatchedStatus & status) override
  {
    Json().str("event", "matched").sint("current", status.current_count).emit();
    if (status.current_count > 0) {
      std::lock_guard<std::mutex> lock(done_.mutex);
      done_.matched = true;
      done_.cv.notify_all();
    }
  }

private:
  Done & done_;
};

int run_pub_view_request(const Options & o)
{
  Done done;
  WriterListener listener(done);
  fdds::DomainParticipant * participant = make_participant(o);
  if (participant == nullptr) {
    std::cerr << "aod_fastdds: cannot create a participant on domain " << o.domain << "\n";
    return 1;
  }
  fdds::TypeSupport type(new msgs::ViewRequest_PubSubType());
  type.register_type(participant);
  const std::string name = ros_name(o, "view_request");
  fdds::Topic * topic = participant->create_topic(
    "rt" + name, type.get_type_name(), fdds::TOPIC_QOS_DEFAULT);
  fdds::Publisher * publisher = participant->create_publisher(fdds::PUBLISHER_QOS_DEFAULT);
  fdds::DataWriterQos qos = fdds::DATAWRITER_QOS_DEFAULT;
  ros_default_qos(qos);
  fdds::DataWriter * writer = publisher->create_datawriter(topic, qos, &listener);
  if (writer == nullptr) {
    std::cerr << "aod_fastdds: cannot create a writer on rt" << name << "\n";
    return 1;
  }
  Json().str("event", "ready").str("mode", "pub-view-request").sint("domain", o.domain)
  .str("topic", name).emit();

  bool matched;
  {
    std::unique_lock<std::mutex> lock(done.mutex);
    matched = done.cv.wait_for(
      lock, std::chrono::duration<double>(o.wait_match), [&] {return done.matched;});
  }
  int status = 0;
  if (!matched) {
    Json().str("event", "error").str("error", "no reader matched").str("topic", name).emit();
    status = 3;
  } else {
    if (o.go_on_stdin) {
      // The writer has matched the reader; the reader may not yet have matched the writer, and
      // a volatile reader drops what a writer sent before that. The peer says when it has.
      Json().str("event", "matched").str("topic", name).emit();
      std::string line;
      std::getline(std::cin, line);
    }
    long count = o.count > 0 ? o.count : 1;
    for (long i = 0; i < count; ++i) {
      msgs::ViewRequest_ msg;
      auto now = std::chrono::system_clock::now().time_since_epoch();
      auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(now).count();
      msg.header().stamp().sec(static_cast<int32_t>(ns / 1000000000));
      msg.header().stamp().nanosec(static_cast<uint32_t>(ns % 1000000000));
      msg.header().frame_id(o.frame_id);
      msg.episode_id(o.episode);
      msg.step(o.step + static_cast<uint32_t>(i));
      msg.scene_id(o.scene);
      msg.index(o.index);
      writer->write(&msg);
      Json m;
      fields(m, msg);
      Json().str("event", "published").str("topic", name)
      .str("type", "bilinear_aod_interfaces/msg/ViewRequest").raw("msg", m.text()).emit();
    }
    if (writer->wait_for_acknowledgments(eprosima::fastrtps::Duration_t(10, 0)) !=
      ReturnCode_t::RETCODE_OK)
    {
      Json().str("event", "error").str("error", "not acknowledged").str("topic", name).emit();
      status = 4;
    }
  }
  participant->delete_contained_entities();
  fdds::DomainParticipantFactory::get_instance()->delete_participant(participant);
  Json().str("event", "done").emit();
  return status;
}

}  // namespace

int main(int argc, char ** argv)
{
  Options o = parse(argc, argv);
  if (o.mode == "sub") {
    return run_sub(o);
  }
  return run_pub_view_request(o);
}
