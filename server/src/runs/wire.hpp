#pragma once
// Wire conversion: every core value the protocol carries becomes its proto
// message here, and every request value the core takes is read here. Frames,
// events and step metrics convert as the recordings' channels do: these call
// biped/mcap/channels.hpp, the one conversion of each.

#include <string>

#include "biped/orbit.hpp"
#include "biped/params.hpp"
#include "biped/run.hpp"
#include "biped/simulation.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

v1::EventType event_type(EventType t);
void to_proto(const StepMetrics& s, v1::StepMetrics& out);
/// A core event as the wire carries it (run id, subscription and missed are the
/// caller's).
void to_proto(const Event& e, v1::Event& out);
/// A request's parameter value as the run driver takes it; `path` names the
/// field in errors (RequestError).
ParamSetting setting_of(const v1::ParamValue& p, const std::string& path);
/// Sets a configuration key from a ParamValue; `path` names the field in
/// errors.
void set_from(RunConfig& config, const Model& model, const v1::ParamValue& p, const std::string& path);
/// Every parameter's value in `config`, as RunInfo lists them.
void add_params(const RunConfig& config, v1::RunInfo& out);
/// RunInfo's short form of its `params`: `controller` and `changed_params` (the values that
/// differ from the defaults hello states). Leaves both empty when `out` has no params.
void add_param_summary(v1::RunInfo& out);
/// The run's ground profile (its vertices; none for flat ground).
void add_terrain(const RunConfig& config, v1::RunInfo& out);
/// A periodic orbit (at a continuation's parameter `value`).
void to_proto(const Orbit& orbit, double value, v1::OrbitInfo& out);
void to_proto(const Bifurcation& b, v1::Bifurcation& out);

}  // namespace biped::server
