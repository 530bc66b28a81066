#pragma once
// Step metrics on the wire: biped::StepMetrics to biped.v1.StepMetrics, and the list of its
// fields for HelloReply. Both are expanded from BIPED_STEP_METRICS (biped/step_metrics.hpp);
// tests/server/test_wire_step.cpp checks the hand-written proto message against that list.

#include "biped/step_metrics.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

/// Copies every metric into its proto field (the core's `R` is `stance_force`).
void step_to_proto(const StepMetrics& s, v1::StepMetrics& out);

/// Appends one StepMetricField per metric, in the list's order, with the proto3 JSON name.
void describe_step_metrics(v1::HelloReply& out);

}  // namespace biped::server
