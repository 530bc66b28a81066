#include "biped/io/model_json.hpp"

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

nlohmann::json model_params_to_json(const ModelParams& p) {
  nlohmann::json j = nlohmann::json::object();
  for (const Field& f : kFields) j[f.first] = p.*(f.second);
  return j;
}

}  // namespace biped::io
