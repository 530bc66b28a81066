#include "biped/mcap/channels.hpp"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>

#include <array>
#include <cmath>
#include <set>

#include "biped/run.hpp"

namespace biped::mcap {
namespace {

const google::protobuf::Descriptor& descriptor_of(RunChannel channel) {
  switch (channel) {
    case RunChannel::kState:
      return *v1::Frame::descriptor();
    case RunChannel::kGrf:
      return *v1::GroundReaction::descriptor();
    case RunChannel::kStep:
      return *v1::StepMetrics::descriptor();
    case RunChannel::kEvents:
      return *v1::Event::descriptor();
    case RunChannel::kScene:
      break;
  }
  return *foxglove::SceneUpdate::descriptor();
}

// depth first: a file after everything it imports, each once
void add_file(const google::protobuf::FileDescriptor& file, std::set<std::string>& seen,
              google::protobuf::FileDescriptorSet& out) {
  if (!seen.insert(file.name()).second) return;
  for (int i = 0; i < file.dependency_count(); ++i) add_file(*file.dependency(i), seen, out);
  file.CopyTo(out.add_file());
}

void set(v1::Vec2* v, const Vec2& p) {
  v->set_x(p.x());
  v->set_z(p.y());
}

// Foxglove's scene types: the sagittal plane is the world's x-z plane (y = 0, z up)
template <typename Point3OrVector3>
void point(Point3OrVector3* p, const Vec2& at) {
  p->set_x(at.x());
  p->set_y(0.0);
  p->set_z(at.y());
}
void identity(foxglove::Pose* pose) { pose->mutable_orientation()->set_w(1.0); }
void colour(foxglove::Color* c, unsigned rgb, double alpha = 1.0) {
  c->set_r(static_cast<double>((rgb >> 16) & 0xFFu) / 255.0);
  c->set_g(static_cast<double>((rgb >> 8) & 0xFFu) / 255.0);
  c->set_b(static_cast<double>(rgb & 0xFFu) / 255.0);
  c->set_a(alpha);
}
void line(foxglove::SceneEntity& e, std::initializer_list<Vec2> points, double thickness, unsigned rgb) {
  foxglove::LinePrimitive* l = e.add_lines();
  l->set_type(foxglove::LinePrimitive::LINE_STRIP);
  identity(l->mutable_pose());
  l->set_thickness(thickness);
  for (const Vec2& p : points) point(l->add_points(), p);
  colour(l->mutable_color(), rgb);
}
void sphere(foxglove::SceneEntity& e, const Vec2& at, double diameter, unsigned rgb) {
  foxglove::SpherePrimitive* s = e.add_spheres();
  point(s->mutable_pose()->mutable_position(), at);
  s->mutable_pose()->mutable_orientation()->set_w(1.0);
  s->mutable_size()->set_x(diameter);
  s->mutable_size()->set_y(diameter);
  s->mutable_size()->set_z(diameter);
  colour(s->mutable_color(), rgb);
}

// the viewer's colours (web/js/figure.js)
constexpr unsigned kTorso = 0x2d3e50, kLeg[2] = {0x1f77b4, 0xff7f0e}, kFoot = 0x111111, kGrf = 0x2a9d8f,
                   kCm = 0xd62828, kGround = 0x8a8a8a;
// ground drawn behind and ahead of the hip, m
constexpr double kGroundBehind = 5.0, kGroundAhead = 10.0;

void stamp(foxglove::SceneEntity& e, double t, const char* id) {
  const std::uint64_t ns = sim_time_ns(t);
  e.mutable_timestamp()->set_seconds(static_cast<std::int64_t>(ns / 1000000000u));
  e.mutable_timestamp()->set_nanos(static_cast<std::int32_t>(ns % 1000000000u));
  e.set_frame_id("world");
  e.set_id(id);
}

}  // namespace

std::string topic(RunChannel channel, std::string_view run_id) {
  static constexpr std::array<const char*, kRunChannelCount> kNames = {"state", "grf", "step", "events", "scene"};
  return "/runs/" + std::string(run_id) + "/" + kNames[static_cast<std::size_t>(channel)];
}

const std::string& schema_name(RunChannel channel) {
  static const std::array<std::string, kRunChannelCount> names = [] {
    std::array<std::string, kRunChannelCount> n;
    for (int i = 0; i < kRunChannelCount; ++i) n[static_cast<std::size_t>(i)] = descriptor_of(RunChannel(i)).full_name();
    return n;
  }();
  return names[static_cast<std::size_t>(channel)];
}

std::string descriptor_set(const google::protobuf::Descriptor& message) {
  google::protobuf::FileDescriptorSet set;
  std::set<std::string> seen;
  add_file(*message.file(), seen, set);
  return set.SerializeAsString();
}

const std::string& schema_data(RunChannel channel) {
  static const std::array<std::string, kRunChannelCount> sets = [] {
    std::array<std::string, kRunChannelCount> s;
    for (int i = 0; i < kRunChannelCount; ++i) s[static_cast<std::size_t>(i)] = descriptor_set(descriptor_of(RunChannel(i)));
    return s;
  }();
  return sets[static_cast<std::size_t>(channel)];
}

bool scene_due(long tick) {
  // tick k begins a new 1/30 s when floor(30 k / 1000) grows
  constexpr long kTicksPerSecond = 1000;
  return tick == 0 || (tick * kSceneRateHz) / kTicksPerSecond != ((tick - 1) * kSceneRateHz) / kTicksPerSecond;
}

std::uint64_t sim_time_ns(double t) { return t > 0.0 ? static_cast<std::uint64_t>(std::llround(t * 1e9)) : 0; }

void to_proto(const Frame& f, std::string_view run_id, v1::Frame& out) {
  out.Clear();
  out.set_run_id(std::string(run_id));
  out.set_sim_time(f.t);
  set(out.mutable_cm(), f.cm);
  set(out.mutable_cm_velocity(), f.cm_velocity);
  set(out.mutable_grf(), f.grf);
  set(out.mutable_stance_foot(), f.stance_leg >= 0 ? f.foot[f.stance_leg] : Vec2::Zero());
  out.set_phase(f.phase == Phase::kStance ? v1::PHASE_STANCE : v1::PHASE_FLIGHT);
  out.set_stance_leg(f.stance_leg);
  set(out.mutable_hip(), f.hip);
  out.set_pitch(f.pitch);
  out.add_leg_angle(f.leg_angle[0]);
  out.add_leg_angle(f.leg_angle[1]);
  out.add_leg_length(f.leg_length[0]);
  out.add_leg_length(f.leg_length[1]);
  out.set_eri(f.eri);
  out.set_steps(static_cast<std::uint32_t>(f.steps));
  out.set_slide(f.slide);
  if (f.has_knees) {
    for (const Vec2& k : f.knee) set(out.add_knee(), k);
  }
}

void to_proto(const Frame& f, v1::GroundReaction& out) {
  out.Clear();
  out.set_sim_time(f.t);
  set(out.mutable_force(), f.grf);
  set(out.mutable_foot(), f.stance_leg >= 0 ? f.foot[f.stance_leg] : Vec2::Zero());
  out.set_stance_leg(f.stance_leg);
}

void to_proto(const StepMetrics& s, v1::StepMetrics& out) {
#define BIPED_STEP_METRIC_TO_PROTO(type, name, proto_name, initial, unit, description) \
  out.set_##proto_name(s.name);
  BIPED_STEP_METRICS(BIPED_STEP_METRIC_TO_PROTO)
#undef BIPED_STEP_METRIC_TO_PROTO
}

v1::EventType event_type(EventType t) {
  switch (t) {
    case EventType::kTouchdown:
      return v1::EVENT_TYPE_TOUCHDOWN;
    case EventType::kLiftoff:
      return v1::EVENT_TYPE_LIFTOFF;
    case EventType::kStepComplete:
      return v1::EVENT_TYPE_STEP_COMPLETE;
    case EventType::kApex:
      return v1::EVENT_TYPE_APEX;
    case EventType::kScuff:
      return v1::EVENT_TYPE_SCUFF;
    case EventType::kFall:
      return v1::EVENT_TYPE_FALL;
    case EventType::kParamChange:
      return v1::EVENT_TYPE_PARAM_CHANGE;
    case EventType::kFinished:
      return v1::EVENT_TYPE_FINISHED;
    case EventType::kSlipStart:
      return v1::EVENT_TYPE_SLIP_START;
    case EventType::kSlipEnd:
      return v1::EVENT_TYPE_SLIP_END;
    case EventType::kPushRecovered:
      return v1::EVENT_TYPE_PUSH_RECOVERED;
  }
  return v1::EVENT_TYPE_UNSPECIFIED;
}

void to_proto(const Event& e, v1::Event& out) {
  out.set_type(event_type(e.type));
  out.set_sim_time(e.t);
  out.set_leg(e.leg);
  if (e.type == EventType::kFall) out.set_reason(to_string(e.reason));
  if (e.type == EventType::kTouchdown || e.type == EventType::kLiftoff || e.type == EventType::kStepComplete) {
    to_proto(e.step, *out.mutable_step());
  }
  if (e.type == EventType::kParamChange && e.key != nullptr) {
    out.set_key(e.key);
    out.set_value(e.value);
  }
  if (e.type == EventType::kSlipStart || e.type == EventType::kSlipEnd || e.type == EventType::kPushRecovered) {
    out.set_value(e.value);
  }
}

void scene(const Frame& f, const Model& model, const Terrain* terrain, foxglove::SceneUpdate& out) {
  out.Clear();
  foxglove::SceneEntity& biped = *out.add_entities();
  stamp(biped, f.t, "biped");
  // the torso from the hip along its pitch (from the upward vertical, positive leaning back),
  // drawn twice the hip-to-torso-CM distance long, as the viewer draws it
  const double torso = 2.0 * model.params().torso_cm_distance;
  const Vec2 head = f.hip + torso * Vec2(-std::sin(f.pitch), std::cos(f.pitch));
  line(biped, {f.hip, head}, 0.05, kTorso);
  for (int leg = 0; leg < 2; ++leg) {
    // an articulated leg bends at its knee
    if (f.has_knees) {
      line(biped, {f.hip, f.knee[leg], f.foot[leg]}, 0.025, kLeg[leg]);
    } else {
      line(biped, {f.hip, f.foot[leg]}, 0.025, kLeg[leg]);
    }
  }
  sphere(biped, f.hip, 0.08, kTorso);
  for (int leg = 0; leg < 2; ++leg) sphere(biped, f.foot[leg], 0.05, kFoot);
  if (f.has_knees) {
    for (int leg = 0; leg < 2; ++leg) sphere(biped, f.knee[leg], 0.05, kLeg[leg]);
  }
  sphere(biped, f.cm, 0.06, kCm);
  const double force = f.grf.norm();
  if (f.stance_leg >= 0 && force > 0.0) {
    // the arrow points along +x of its pose: turn x onto the force about y
    const double length = force * kGrfArrowMetresPerNewton;
    const double angle = std::atan2(-f.grf.y(), f.grf.x());
    foxglove::ArrowPrimitive* a = biped.add_arrows();
    point(a->mutable_pose()->mutable_position(), f.foot[f.stance_leg]);
    a->mutable_pose()->mutable_orientation()->set_y(std::sin(angle / 2.0));
    a->mutable_pose()->mutable_orientation()->set_w(std::cos(angle / 2.0));
    const double head_length = std::min(0.1, 0.3 * length);
    a->set_shaft_length(length - head_length);
    a->set_shaft_diameter(0.02);
    a->set_head_length(head_length);
    a->set_head_diameter(0.06);
    colour(a->mutable_color(), kGrf);
  }

  foxglove::SceneEntity& ground = *out.add_entities();
  stamp(ground, f.t, "ground");
  foxglove::LinePrimitive* l = ground.add_lines();
  l->set_type(foxglove::LinePrimitive::LINE_STRIP);
  identity(l->mutable_pose());
  l->set_thickness(0.02);
  colour(l->mutable_color(), kGround);
  const double from = f.hip.x() - kGroundBehind, to = f.hip.x() + kGroundAhead;
  auto height = [terrain](double x) { return terrain != nullptr ? terrain->height(x) : 0.0; };
  point(l->add_points(), Vec2(from, height(from)));
  if (terrain != nullptr) {
    for (const Vec2& v : terrain->vertices()) {
      if (v.x() > from && v.x() < to) point(l->add_points(), v);
    }
  }
  point(l->add_points(), Vec2(to, height(to)));
}

}  // namespace biped::mcap
