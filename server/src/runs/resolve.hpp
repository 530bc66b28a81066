#pragma once
// Request resolution: what a createRun request asks for, checked whole
// (scenario, every parameter, the integrator, duration and pacing) before a run
// exists. Errors are RequestError naming the request's field.

#include <string>

#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/server/config.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

// What a creation request resolves to: its scenario, configuration and
// schedule.
struct Resolved {
  const Scenario* scenario = nullptr;
  RunConfig config;
  std::vector<ScheduledChange> schedule;
  RunSpec spec() const { return {scenario->name, config, schedule}; }
};

/// `field` names the request in error fields ("createRun"; "analyze.run" for an analysis).
Resolved resolve(const v1::CreateRunRequest& req, const Model& model, const std::string& field = "createRun");

/// How a run is paced: real time, a multiple of it, or as fast as possible.
struct Pacing {
  v1::Pacing pacing = v1::PACING_REALTIME;
  /// Multiple of real time (1 unless PACING_MULTIPLE).
  double speed = 1.0;
  bool afap = false;
};

Pacing resolve_pacing(const v1::CreateRunRequest& req, const Limits& limits);

}  // namespace biped::server
