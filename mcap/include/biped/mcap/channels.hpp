#pragma once
// A run's channels: the topics, schemas and message encoders that an MCAP recording and a live
// Foxglove connection carry for one run (docs/foxglove.md). Every message is protobuf; each
// schema is a serialized google.protobuf.FileDescriptorSet of the message's file and all it
// imports, as Foxglove and the MCAP readers decode them.
//
//   /runs/{id}/state   biped.v1.Frame           every tick: CM, velocity, phase, pitch, legs, ...
//   /runs/{id}/grf     biped.v1.GroundReaction  every tick: the force on the stance foot, the foot
//   /runs/{id}/step    biped.v1.StepMetrics     each completed step
//   /runs/{id}/events  biped.v1.Event           each event of the run
//   /runs/{id}/scene   foxglove.SceneUpdate     the biped drawn in the sagittal plane (x-z)
//
// This is also where core values become these proto messages for the server (frames, events,
// step metrics): one conversion for every front end.

#include <cstdint>
#include <string>
#include <string_view>

#include "biped/model.hpp"
#include "biped/simulation.hpp"
#include "biped/step_metrics.hpp"
#include "biped/terrain.hpp"
#include "biped/v1/biped.pb.h"
#include "foxglove/SceneUpdate.pb.h"

namespace biped::mcap {

/// The channels of a run, in the order a recording adds them (their MCAP channel ids).
enum class RunChannel : std::uint8_t { kState = 0, kGrf, kStep, kEvents, kScene };
inline constexpr int kRunChannelCount = 5;

/// The channel's topic for run `run_id`: "/runs/{run_id}/state", ...
std::string topic(RunChannel channel, std::string_view run_id);
/// The full name of the channel's message type ("biped.v1.Frame", "foxglove.SceneUpdate").
const std::string& schema_name(RunChannel channel);
/// The serialized FileDescriptorSet of the channel's message type: its file and every file it
/// imports, dependencies first.
const std::string& schema_data(RunChannel channel);
/// The message encoding and schema encoding of every channel.
inline constexpr const char* kMessageEncoding = "protobuf";
inline constexpr const char* kSchemaEncoding = "protobuf";

/// The serialized FileDescriptorSet of any message type (the file that defines it and its
/// imports, dependencies first).
std::string descriptor_set(const google::protobuf::Descriptor& message);

/// Frame rate of the scene channel in a recording, per simulated second.
inline constexpr int kSceneRateHz = 30;
/// Whether tick `tick` (of kTickSeconds) carries a scene in a recording: tick 0 and each tick
/// that begins a new 1/kSceneRateHz of simulated time (30 per simulated second).
bool scene_due(long tick);

/// Simulated time in ns, as a message's log and publish time: a tick's exactly, an event's
/// rounded to the ns.
std::uint64_t sim_time_ns(double t);

/// A frame as the wire and the state channel carry it; `seq` and `missed` are the caller's.
void to_proto(const Frame& f, std::string_view run_id, v1::Frame& out);
/// The ground reaction of a frame (the grf channel).
void to_proto(const Frame& f, v1::GroundReaction& out);
/// Copies every metric into its proto field (the core's `R` is `stance_force`).
void to_proto(const StepMetrics& s, v1::StepMetrics& out);
v1::EventType event_type(EventType t);
/// A core event as the wire carries it (run id, subscription and missed are the caller's).
void to_proto(const Event& e, v1::Event& out);

/// The biped at frame `f` as Foxglove's 3D panel draws it: entity "biped" (torso, legs, feet,
/// hip, CM, the GRF as an arrow of kGrfArrowMetresPerNewton) and entity "ground" (the ground
/// profile 5 m behind to 10 m ahead of the hip), in frame "world" (x forward, y = 0, z up).
void scene(const Frame& f, const Model& model, const Terrain* terrain, foxglove::SceneUpdate& out);
/// Arrow length per newton of GRF in the scene, m/N (as the viewer draws it).
inline constexpr double kGrfArrowMetresPerNewton = 0.4 / 1000.0;

}  // namespace biped::mcap
