#include "resolve.hpp"

#include <array>
#include <memory>
#include <sstream>
#include <vector>

#include "biped/terrain.hpp"

#include "biped/server/request_error.hpp"
#include "wire.hpp"

namespace biped::server {

Resolved resolve(const v1::CreateRunRequest& req, const Model& model, const std::string& field) {
  Resolved out;
  const std::string scenario_name = req.scenario().empty() ? "steady" : req.scenario();
  try {
    out.scenario = &find_scenario(scenario_name);
  } catch (const InvalidParameter& e) {
    throw RequestError("unknown_scenario", e.what(), field + ".scenario");
  }
  out.config = out.scenario->config;
  if (req.terrain_size() > 0) {
    auto points = std::make_shared<std::vector<std::array<double, 2>>>();
    std::vector<Eigen::Vector2d> vertices;
    for (const v1::Vec2& v : req.terrain()) {
      points->push_back({v.x(), v.z()});
      vertices.emplace_back(v.x(), v.z());
    }
    try {
      Terrain check(std::move(vertices));
    } catch (const InvalidParameter& e) {
      throw RequestError("invalid_parameter", field + ".terrain: " + std::string(e.what()).substr(9), field + ".terrain");
    }
    out.config.terrain.points = std::move(points);
    out.config.terrain.kind = TerrainKind::kProfile;
  }
  for (int i = 0; i < req.params_size(); ++i) {
    set_from(out.config, model, req.params(i), field + ".params[" + std::to_string(i) + "]");
  }
  if (req.terrain_size() > 0 && out.config.terrain.kind != TerrainKind::kProfile) {
    throw RequestError("invalid_value",
                       field + ".terrain: vertices are given but the parameters set terrain to '" +
                           get_param_text(out.config, "terrain") + "'",
                       field + ".terrain");
  }
  try {
    if (!req.integrator().empty()) biped::set_param(out.config, model, "integrator", req.integrator());
    if (req.has_duration_s()) biped::set_param(out.config, model, "duration", req.duration_s());
    validate(out.config, model);
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
  out.schedule = scenario_schedule(*out.scenario, out.config);
  return out;
}

Pacing resolve_pacing(const v1::CreateRunRequest& req, const Limits& limits) {
  Pacing out;
  switch (req.pacing()) {
    case v1::PACING_UNSPECIFIED:
    case v1::PACING_REALTIME:
      out.pacing = v1::PACING_REALTIME;
      break;
    case v1::PACING_MULTIPLE:
      if (!(req.speed() > 0.0 && req.speed() <= limits.max_speed)) {
        std::ostringstream m;
        m << "createRun.speed: a multiple of real time in (0, " << limits.max_speed
          << "] is required for PACING_MULTIPLE, got " << req.speed();
        throw RequestError("out_of_range", m.str(), "createRun.speed");
      }
      out.pacing = v1::PACING_MULTIPLE;
      out.speed = req.speed();
      break;
    case v1::PACING_AS_FAST_AS_POSSIBLE:
      out.pacing = v1::PACING_AS_FAST_AS_POSSIBLE;
      out.afap = true;
      break;
    default:
      throw RequestError("invalid_value", "createRun.pacing: unknown value " + std::to_string(req.pacing()),
                         "createRun.pacing");
  }
  if (out.pacing == v1::PACING_REALTIME && req.speed() != 0.0 && req.speed() != 1.0) {
    throw RequestError("invalid_value", "createRun.speed: only PACING_MULTIPLE takes a speed (use it for xN)",
                       "createRun.speed");
  }
  return out;
}

}  // namespace biped::server
