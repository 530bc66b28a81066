#include "biped/io/model_json.hpp"

#include "biped/terrain.hpp"

#include <fstream>
#include <sstream>
#include <utility>

#include <nlohmann/json.hpp>

namespace biped::io {
namespace {

using Field = std::pair<const char*, double ModelParams::*>;
constexpr Field kFields[] = {
    {"torso_mass", &ModelParams::torso_mass},
    {"torso_inertia", &ModelParams::torso_inertia},
    {"torso_cm_distance", &ModelParams::torso_cm_distance},
    {"leg_mass", &ModelParams::leg_mass},
    {"leg_inertia", &ModelParams::leg_inertia},
    {"leg_cm_distance", &ModelParams::leg_cm_distance},
    {"foot_mass", &ModelParams::foot_mass},
    {"nominal_leg_length", &ModelParams::nominal_leg_length},
    {"gravity", &ModelParams::gravity},
    {"min_leg_length", &ModelParams::min_leg_length},
    {"max_leg_length", &ModelParams::max_leg_length},
};

}  // namespace

ModelParams model_params_from_json(const nlohmann::json& j) {
  if (!j.is_object()) throw InvalidParameter("model_file", "must be a JSON object");
  ModelParams p;
  for (const auto& [key, value] : j.items()) {
    const Field* found = nullptr;
    for (const Field& f : kFields) {
      if (key == f.first) found = &f;
    }
    if (found == nullptr) {
      std::string known;
      for (const Field& f : kFields) known += (known.empty() ? "" : ", ") + std::string(f.first);
      throw InvalidParameter(key, "unknown model parameter; known: " + known);
    }
    if (!value.is_number()) throw InvalidParameter(key, "must be a number");
    p.*(found->second) = value.get<double>();
  }
  Model check(p);  // validates ranges, naming the field
  return p;
}

Model load_model_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InvalidParameter("model_file", "cannot open '" + path + "'");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw InvalidParameter("model_file", "'" + path + "' is not valid JSON: " + e.what());
  }
  return Model(model_params_from_json(j));
}

std::shared_ptr<const std::vector<std::array<double, 2>>> load_terrain_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InvalidParameter("terrain", "cannot open '" + path + "'");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw InvalidParameter("terrain", "'" + path + "' is not valid JSON: " + e.what());
  }
  if (j.is_object() && j.contains("vertices")) j = j["vertices"];
  if (!j.is_array()) {
    throw InvalidParameter("terrain", "'" + path + "' must hold an array of [x, z] vertices (or {\"vertices\": [...]})");
  }
  auto points = std::make_shared<std::vector<std::array<double, 2>>>();
  for (size_t i = 0; i < j.size(); ++i) {
    const nlohmann::json& v = j[i];
    if (!v.is_array() || v.size() != 2 || !v[0].is_number() || !v[1].is_number()) {
      throw InvalidParameter("terrain", "'" + path + "': vertex " + std::to_string(i) + " must be [x, z], two numbers in m");
    }
    points->push_back({v[0].get<double>(), v[1].get<double>()});
  }
  std::vector<Eigen::Vector2d> check;
  for (const auto& p : *points) check.emplace_back(p[0], p[1]);
  try {
    Terrain t(std::move(check));
  } catch (const InvalidParameter& e) {
    throw InvalidParameter("terrain", "'" + path + "': " + std::string(e.what()).substr(std::string("terrain: ").size()));
  }
  return points;
}

nlohmann::json model_params_to_json(const ModelParams& p) {
  nlohmann::json j = nlohmann::json::object();
  for (const Field& f : kFields) j[f.first] = p.*(f.second);
  return j;
}

}  // namespace biped::io
