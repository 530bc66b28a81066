#pragma once
// Model parameters from JSON. Every key of ModelParams may appear; unknown keys, non-numbers and
// out-of-range values are refused with an InvalidParameter naming the field.

#include <array>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "biped/model.hpp"

namespace biped::io {

ModelParams model_params_from_json(const nlohmann::json& j);
/// Reads and validates a model file; throws InvalidParameter (field "model_file" for I/O or
/// syntax errors, the parameter's name otherwise).
Model load_model_file(const std::string& path);
nlohmann::json model_params_to_json(const ModelParams& p);

/// A ground profile from a JSON file: an array of [x, z] vertices in m, or an object with one,
/// {"vertices": [[x, z], ...]}. Checked as a profile (biped/terrain.hpp); throws
/// InvalidParameter (field "terrain") naming the file and what is wrong.
std::shared_ptr<const std::vector<std::array<double, 2>>> load_terrain_file(const std::string& path);

}  // namespace biped::io
