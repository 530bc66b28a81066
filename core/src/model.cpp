#include "biped/model.hpp"

#include <cmath>
#include <sstream>

namespace biped {
namespace {

void require_range(const char* field, double value, double lo, double hi, bool lo_open) {
  const bool ok = std::isfinite(value) && (lo_open ? value > lo : value >= lo) && value <= hi;
  if (!ok) {
    std::ostringstream msg;
    msg << "must be a finite number in " << (lo_open ? "(" : "[") << lo << ", " << hi << "], got "
        << value;
    throw InvalidParameter(field, msg.str());
  }
}

}  // namespace

Model::Model(const ModelParams& p) : p_(p) {
  require_range("torso_mass", p.torso_mass, 0.0, 1e4, true);
  require_range("torso_inertia", p.torso_inertia, 0.0, 1e4, true);
  require_range("torso_cm_distance", p.torso_cm_distance, 0.0, 5.0, false);
  require_range("leg_mass", p.leg_mass, 0.0, 1e4, true);
  require_range("leg_inertia", p.leg_inertia, 0.0, 1e4, true);
  require_range("leg_cm_distance", p.leg_cm_distance, 0.0, 5.0, false);
  require_range("foot_mass", p.foot_mass, 0.0, 1e4, true);
  require_range("nominal_leg_length", p.nominal_leg_length, 0.0, 5.0, true);
  require_range("gravity", p.gravity, 0.0, 100.0, true);
  require_range("min_leg_length", p.min_leg_length, 0.0, 5.0, true);
  require_range("max_leg_length", p.max_leg_length, 0.0, 10.0, true);
  if (!(p.min_leg_length < p.nominal_leg_length && p.nominal_leg_length < p.max_leg_length)) {
    throw InvalidParameter("nominal_leg_length",
                           "must lie strictly between min_leg_length and max_leg_length");
  }
  total_mass_ = p.torso_mass + 2.0 * (p.leg_mass + p.foot_mass);
  pitch_inertia_inverse_ = 1.0 / (p.torso_inertia + p.torso_mass * p.torso_cm_distance * p.torso_cm_distance);
  foot_mass_inverse_ = 1.0 / p.foot_mass;
}

}  // namespace biped
