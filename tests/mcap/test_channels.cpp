// A run's channels: the schemas are whole FileDescriptorSets that a pool rebuilds with no other
// input, the encoders carry the core's values, the scene is due 30 times per simulated second,
// and a recorded run holds one state and one GRF message per tick.

#include <gtest/gtest.h>

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/dynamic_message.h>

#include <set>

#include "biped/mcap/run_recording.hpp"
#include "biped/scenario.hpp"

namespace biped::mcap {
namespace {

namespace pb = google::protobuf;

TEST(McapChannels, EachSchemaIsAFileDescriptorSetThatBuildsItsMessageAlone) {
  for (int i = 0; i < kRunChannelCount; ++i) {
    const auto channel = static_cast<RunChannel>(i);
    pb::FileDescriptorSet set;
    ASSERT_TRUE(set.ParseFromString(schema_data(channel)));
    // every file after its imports: a pool built in this order needs nothing else
    pb::DescriptorPool pool;
    std::set<std::string> files;
    for (const pb::FileDescriptorProto& f : set.file()) {
      for (const std::string& dep : f.dependency()) EXPECT_EQ(files.count(dep), 1u) << f.name() << " needs " << dep;
      ASSERT_NE(pool.BuildFile(f), nullptr) << f.name();
      files.insert(f.name());
    }
    EXPECT_NE(pool.FindMessageTypeByName(schema_name(channel)), nullptr) << schema_name(channel);
  }
  EXPECT_EQ(schema_name(RunChannel::kScene), "foxglove.SceneUpdate");
  EXPECT_EQ(schema_name(RunChannel::kState), "biped.v1.Frame");
  EXPECT_EQ(schema_name(RunChannel::kGrf), "biped.v1.GroundReaction");
  pb::FileDescriptorSet scene;
  ASSERT_TRUE(scene.ParseFromString(schema_data(RunChannel::kScene)));
  std::set<std::string> names;
  for (const auto& f : scene.file()) names.insert(f.name());
  for (const char* f : {"google/protobuf/timestamp.proto", "google/protobuf/duration.proto",
                        "foxglove/SceneEntity.proto", "foxglove/LinePrimitive.proto", "foxglove/Color.proto"}) {
    EXPECT_EQ(names.count(f), 1u) << f;
  }
  EXPECT_EQ(topic(RunChannel::kEvents, "r7"), "/runs/r7/events");
}

TEST(McapChannels, TheSceneIsDueThirtyTimesPerSimulatedSecond) {
  int due = 0;
  for (long k = 0; k < 1000; ++k) due += scene_due(k) ? 1 : 0;
  EXPECT_EQ(due, 30);
  EXPECT_TRUE(scene_due(0));
  EXPECT_FALSE(scene_due(1));
  EXPECT_TRUE(scene_due(34));  // 30 * 34 / 1000 = 1
  EXPECT_EQ(sim_time_ns(1.234), 1234000000u);
  EXPECT_EQ(sim_time_ns(-1.0), 0u);
}

TEST(McapChannels, EncodersCarryTheFrameAndTheSceneDrawsTheBiped) {
  auto model = std::make_shared<const Model>();
  biped::Run run(model, make_run_spec(find_scenario("steady"), find_scenario("steady").config));
  while (run.frame().stance_leg < 0) ASSERT_TRUE(run.tick());
  const Frame f = run.frame();
  v1::Frame state;
  to_proto(f, "r1", state);
  EXPECT_EQ(state.run_id(), "r1");
  EXPECT_EQ(state.sim_time(), f.t);
  EXPECT_EQ(state.cm().x(), f.cm.x());
  EXPECT_EQ(state.cm_velocity().z(), f.cm_velocity.y());
  EXPECT_EQ(state.phase(), v1::PHASE_STANCE);
  EXPECT_EQ(state.pitch(), f.pitch);
  v1::GroundReaction grf;
  to_proto(f, grf);
  EXPECT_EQ(grf.force().z(), f.grf.y());
  EXPECT_EQ(grf.foot().x(), f.foot[f.stance_leg].x());
  EXPECT_EQ(grf.stance_leg(), f.stance_leg);

  foxglove::SceneUpdate s;
  scene(f, *model, run.sim().terrain(), s);
  ASSERT_EQ(s.entities_size(), 2);
  const foxglove::SceneEntity& biped = s.entities(0);
  EXPECT_EQ(biped.id(), "biped");
  EXPECT_EQ(biped.frame_id(), "world");
  EXPECT_EQ(biped.lines_size(), 3);    // torso, two legs
  EXPECT_EQ(biped.spheres_size(), 4);  // hip, two feet, CM
  ASSERT_EQ(biped.arrows_size(), 1);   // the GRF in stance
  const foxglove::ArrowPrimitive& a = biped.arrows(0);
  EXPECT_EQ(a.pose().position().x(), f.foot[f.stance_leg].x());
  EXPECT_NEAR(a.shaft_length() + a.head_length(), f.grf.norm() * kGrfArrowMetresPerNewton, 1e-12);
  // the arrow's +x turned onto the force: R_y(angle) x = (cos, 0, -sin)
  const double qy = a.pose().orientation().y(), qw = a.pose().orientation().w();
  const double angle = 2.0 * std::atan2(qy, qw);
  EXPECT_NEAR(std::cos(angle), f.grf.x() / f.grf.norm(), 1e-12);
  EXPECT_NEAR(-std::sin(angle), f.grf.y() / f.grf.norm(), 1e-12);
  // the legs end at the feet, in the sagittal plane
  EXPECT_EQ(biped.lines(1).points(1).x(), f.foot[0].x());
  EXPECT_EQ(biped.lines(1).points(1).y(), 0.0);
  EXPECT_EQ(biped.lines(1).points(1).z(), f.foot[0].y());
  EXPECT_EQ(s.entities(1).id(), "ground");
  EXPECT_GE(s.entities(1).lines(0).points_size(), 2);
}

class Counting final : public Output {
 public:
  void write(std::string_view b) override { bytes += b.size(); }
  std::size_t bytes = 0;
};

TEST(McapChannels, ARecordedRunHoldsAStateAndAGrfPerTickAndAStepPerCompletedStep) {
  auto model = std::make_shared<const Model>();
  RunConfig config = find_scenario("steady").config;
  config.duration = 2.0;
  biped::Run run(model, make_run_spec(find_scenario("steady"), config));
  Counting out;
  Writer w(out, kLibrary);
  RunRecording rec(w, "r3");
  long ticks = 0;
  int completed = 0, events = 0;
  for (;;) {
    rec.record(run);
    ++ticks;
    if (!run.tick()) break;
    for (const Event& e : run.events()) {
      ++events;
      completed += e.type == EventType::kStepComplete ? 1 : 0;
    }
  }
  w.finish();
  EXPECT_EQ(ticks, 2001);
  EXPECT_GT(completed, 3);
  EXPECT_EQ(w.message_count(), static_cast<std::uint64_t>(2 * ticks + completed + events + 60 + 1));
  EXPECT_EQ(w.bytes_written(), out.bytes);
}

}  // namespace
}  // namespace biped::mcap
