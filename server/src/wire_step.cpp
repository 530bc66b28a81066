#include "biped/server/wire_step.hpp"

#include "biped/mcap/channels.hpp"

namespace biped::server {

void step_to_proto(const StepMetrics& s, v1::StepMetrics& out) { mcap::to_proto(s, out); }

void describe_step_metrics(v1::HelloReply& out) {
  const google::protobuf::Descriptor* message = v1::StepMetrics::descriptor();
  for (const StepMetricField& f : step_metric_fields()) {
    // the test of this file proves every listed field exists in the proto
    const google::protobuf::FieldDescriptor* field = message->FindFieldByName(f.proto_name);
    v1::StepMetricField* info = out.add_step_metrics();
    info->set_name(f.proto_name);
    info->set_json_name(field != nullptr ? field->json_name() : f.proto_name);
    info->set_unit(f.unit);
    info->set_description(f.description);
  }
}

}  // namespace biped::server
