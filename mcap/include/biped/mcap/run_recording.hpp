#pragma once
// A run as an MCAP recording: its channels (biped/mcap/channels.hpp) on a Writer, fed one tick
// at a time. biped-sim's --mcap and the server's /runs/{id}/recording.mcap both write through
// this class, so the same run gives the same bytes from either.
//
// What each tick adds, in time order: the events of the tick (each on /events, and a completed
// step's metrics on /step) at their own simulated times, then the tick's frame on /state and
// /grf, then the scene when one is due (kSceneRateHz). Log and publish times are the simulated
// time in ns.

#include <string>

#include "biped/mcap/channels.hpp"
#include "biped/mcap/writer.hpp"
#include "biped/run.hpp"

namespace biped::mcap {

/// The writer's library string in the Header.
inline constexpr const char* kLibrary = "biped-running mcap writer 1";

class RunRecording {
 public:
  /// Adds the run's schemas and channels to `writer` (which must hold no message yet).
  RunRecording(Writer& writer, std::string run_id);

  /// Records `run` as it is now: the events of its last tick and its frame at tick_index().
  /// Called at tick 0 and after each tick(), the run's every tick is recorded.
  void record(const Run& run);

 private:
  void add(RunChannel channel, std::uint64_t time, const google::protobuf::Message& m);

  Writer& writer_;
  std::string run_id_;
  std::uint16_t channels_[kRunChannelCount] = {};
  std::string buffer_;
  v1::Frame frame_;
  v1::GroundReaction grf_;
  v1::Event event_;
  v1::StepMetrics step_;
  foxglove::SceneUpdate scene_;
};

}  // namespace biped::mcap
