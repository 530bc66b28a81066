#pragma once
// The Biped Running Model of the paper (Fig. 2, Table I): a torso, a revolute hip carrying two
// telescoping legs, and a point-mass foot on each leg's prismatic joint. Planar, 7 DOF.
//
// A `Model` is validated once and then immutable; any number of simulations share one.

#include <stdexcept>
#include <string>

namespace biped {

/// Raised when a parameter is outside its allowed range; `field()` names it.
class InvalidParameter : public std::invalid_argument {
 public:
  InvalidParameter(std::string field, const std::string& message)
      : std::invalid_argument(field + ": " + message), field_(std::move(field)) {}
  const std::string& field() const noexcept { return field_; }

 private:
  std::string field_;
};

/// A change refused because its key is fixed once a run starts.
class NotLive : public InvalidParameter {
 public:
  explicit NotLive(std::string field)
      : InvalidParameter(std::move(field), "is fixed when a run starts and cannot change live") {}
};

/// Physical parameters of the model, SI units. Defaults are Table I of the paper.
struct ModelParams {
  /// Torso mass, kg.
  double torso_mass = 48.3;
  /// Torso rotational inertia about its CM, kg m^2.
  double torso_inertia = 8.12;
  /// Distance from the hip up to the torso CM, m.
  double torso_cm_distance = 0.34;
  /// Mass of one leg (without its foot), kg.
  double leg_mass = 11.5;
  /// Rotational inertia of one leg about its CM, kg m^2.
  double leg_inertia = 1.03;
  /// Distance from the hip down the leg to the leg CM, m.
  double leg_cm_distance = 0.384;
  /// Point mass of one foot, kg.
  double foot_mass = 1.0;
  /// Nominal leg length, hip to foot, m (Table I "0.8 (nominal)").
  double nominal_leg_length = 0.8;
  /// Gravitational acceleration, m/s^2 (acts along -z).
  double gravity = 9.81;
  /// Shortest leg the prismatic joint allows, m; shorter ends the run.
  double min_leg_length = 0.3;
  /// Longest leg the prismatic joint allows, m; longer ends the run.
  double max_leg_length = 1.1;
};

/// A validated, immutable model with derived quantities.
class Model {
 public:
  /// Validates `params`; throws `InvalidParameter` naming the first bad field.
  explicit Model(const ModelParams& params = {});

  const ModelParams& params() const noexcept { return p_; }
  /// Whole-body mass, kg (73.3 with Table I).
  double total_mass() const noexcept { return total_mass_; }
  /// Whole-body weight m g, N.
  double weight() const noexcept { return total_mass_ * p_.gravity; }
  /// 1 / (torso inertia about the hip), the constant pitch entry of the inverse mass diagonal.
  double pitch_inertia_inverse() const noexcept { return pitch_inertia_inverse_; }
  /// 1 / foot mass.
  double foot_mass_inverse() const noexcept { return foot_mass_inverse_; }

 private:
  ModelParams p_;
  double total_mass_;
  double pitch_inertia_inverse_;
  double foot_mass_inverse_;
};

}  // namespace biped
