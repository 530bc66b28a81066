#include "biped/mcap/run_recording.hpp"

namespace biped::mcap {

RunRecording::RunRecording(Writer& writer, std::string run_id) : writer_(writer), run_id_(std::move(run_id)) {
  for (int i = 0; i < kRunChannelCount; ++i) {
    const auto channel = static_cast<RunChannel>(i);
    const std::uint16_t schema = writer_.add_schema(schema_name(channel), kSchemaEncoding, schema_data(channel));
    channels_[i] = writer_.add_channel(schema, topic(channel, run_id_), kMessageEncoding);
  }
}

void RunRecording::add(RunChannel channel, std::uint64_t time, const google::protobuf::Message& m) {
  buffer_.clear();
  m.AppendToString(&buffer_);
  writer_.message(channels_[static_cast<int>(channel)], time, time, buffer_);
}

void RunRecording::record(const Run& run) {
  for (const Event& e : run.events()) {
    event_.Clear();
    to_proto(e, event_);
    event_.set_run_id(run_id_);
    add(RunChannel::kEvents, sim_time_ns(e.t), event_);
    if (e.type == EventType::kStepComplete) {
      to_proto(e.step, step_);
      add(RunChannel::kStep, sim_time_ns(e.t), step_);
    }
  }
  const Frame f = run.frame();
  const std::uint64_t t = sim_time_ns(static_cast<double>(run.tick_index()) * kTickSeconds);
  to_proto(f, run_id_, frame_);
  frame_.set_seq(static_cast<std::uint32_t>(run.tick_index()));
  add(RunChannel::kState, t, frame_);
  to_proto(f, grf_);
  add(RunChannel::kGrf, t, grf_);
  if (scene_due(run.tick_index())) {
    scene(f, run.sim().model(), run.sim().terrain(), scene_);
    add(RunChannel::kScene, t, scene_);
  }
}

}  // namespace biped::mcap
