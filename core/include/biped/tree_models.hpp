#pragma once
// The biped's two models as planar trees (biped/tree.hpp): the paper's telescoping legs and an
// articulated leg (thigh, shank, knee, point foot) split from Table I's leg by Winter's
// anthropometric table. Both have 7 coordinates:
//
//   index  telescoping                  articulated
//   0, 1   x, z: hip position in W, m   the same
//   2      pitch: torso from the upward vertical, rad (positive leans back)
//   3, 4   hip_0, hip_1: leg (thigh) angle relative to the torso, rad, counter-clockwise
//   5, 6   length_0, length_1: hip to   knee_0, knee_1: knee flexion, rad; positive bends the
//          foot along the leg, m        shank back (clockwise relative to the thigh)
//
// The tree's hip angles are relative to the torso (a joint's own coordinate); the closed form
// (biped/dynamics.hpp) uses absolute leg angles, angle_i = pitch + hip_i: a constant linear
// map, q_closed = T q_tree.

#include "biped/dynamics.hpp"
#include "biped/model.hpp"
#include "biped/tree.hpp"

namespace biped {

/// Coordinates of both tree models.
enum TreeCoord : int { kTreeX = 0, kTreeZ = 1, kTreePitch = 2, kTreeHip0 = 3, kTreeHip1 = 4 };
constexpr int tree_hip_index(int leg) { return kTreeHip0 + leg; }
/// The telescoping model's leg length, the articulated model's knee flexion.
constexpr int tree_leg_index(int leg) { return 5 + leg; }

/// The paper's model (Table I) as a tree: x and z slides, the torso's pitch hinge, two legs on
/// hinges at the hip, and each foot a point mass on a slide along its leg. Points: `hip`,
/// `foot_0`, `foot_1`.
Tree telescoping_tree(const Model& model);

/// T of q_closed = T q_tree (and qd alike); M_tree = T^T M_closed T, h_tree = T^T h_closed,
/// J_tree = J_closed T.
MatQ telescoping_map();
/// Closed-form coordinates from tree coordinates, and back.
VecQ telescoping_from_tree(const TreeVec& q_tree);
TreeVec tree_from_telescoping(const VecQ& q_closed);

/// How the articulated leg splits Table I's leg. The segment ratios are Winter, "Biomechanics
/// and Motor Control of Human Movement", 4th ed. (2009), Table 4.1: masses as fractions of body
/// mass, lengths as fractions of body height H, centres of mass from the proximal joint and
/// radii of gyration about the centre of mass as fractions of the segment's length. Only the
/// ratios matter: the masses are scaled so that thigh + shank = Table I's leg mass, the lengths
/// so that the hip-to-foot distance at `nominal_knee_flexion` = Table I's nominal leg length.
struct ArticulatedLeg {
  /// Thigh and shank ("leg") mass, fractions of body mass (Winter: 0.100, 0.0465).
  double thigh_mass_fraction = 0.100;
  double shank_mass_fraction = 0.0465;
  /// Thigh and shank length, fractions of body height (Winter: 0.245 H, 0.246 H).
  double thigh_length_fraction = 0.245;
  double shank_length_fraction = 0.246;
  /// Centre of mass from the proximal joint, fraction of the segment (Winter: 0.433, 0.433).
  double thigh_cm_fraction = 0.433;
  double shank_cm_fraction = 0.433;
  /// Radius of gyration about the centre of mass, fraction of the segment (Winter: 0.323, 0.302).
  double thigh_gyration_fraction = 0.323;
  double shank_gyration_fraction = 0.302;
  /// Knee flexion at which the hip-to-foot distance is the nominal leg length, rad (20 degrees,
  /// about a runner's knee at touchdown).
  double nominal_knee_flexion = 0.35;
  /// The one-sided knee limit near full extension: flexion never below this, rad (3 degrees;
  /// a straight knee is a singular leg, whose length cannot be driven by the knee).
  double min_knee_flexion = 0.05;
  /// The other end of the knee's range, rad (leaving it ends a run, like the leg-length range).
  double max_knee_flexion = 2.4;
};

/// The segments `ArticulatedLeg` gives for a model (one leg; SI units).
struct ArticulatedSegments {
  /// Hip to knee and knee to foot, m.
  double thigh_length = 0.0, shank_length = 0.0;
  /// Segment masses, kg; the shank's does not include the foot.
  double thigh_mass = 0.0, shank_mass = 0.0;
  /// Centres of mass from the hip (thigh) and from the knee (shank), along the segment, m.
  double thigh_cm = 0.0, shank_cm = 0.0;
  /// Rotational inertias about the segments' centres of mass, kg m^2.
  double thigh_inertia = 0.0, shank_inertia = 0.0;
  /// The Table I foot's point mass at the end of the shank, kg.
  double foot_mass = 0.0;
};

/// Validates `leg` (fractions in (0, 1], 0 <= min < nominal < max flexion < pi) and splits the
/// model's leg; throws `InvalidParameter` naming the field.
ArticulatedSegments articulated_segments(const Model& model, const ArticulatedLeg& leg = {});

/// The articulated model as a tree: x and z slides, the torso's pitch hinge, per leg a thigh on
/// a hinge at the hip and a shank on a (clockwise-positive) hinge at the knee; the foot's point
/// mass is part of the shank body, at its end. Points: `hip`, `knee_0`, `knee_1`, `foot_0`,
/// `foot_1`. Total mass equals the telescoping model's.
Tree articulated_tree(const Model& model, const ArticulatedLeg& leg = {});

/// Knee flexion that puts the foot `length` from the hip, rad (law of cosines; clamped to a
/// straight or a folded knee when the length is out of reach).
double knee_flexion_for_length(const ArticulatedSegments& segments, double length);

/// The virtual leg: the hip-to-foot vector, the quantity the paper's rules command.
struct VirtualLeg {
  /// Angle from the downward vertical, rad, positive with the foot ahead of the hip.
  double angle = 0.0;
  /// Hip-to-foot distance, m.
  double length = 0.0;
  /// d(angle, length) / dq: row 0 the angle's, row 1 the length's.
  PointJacobian jacobian;
};

/// The virtual leg from point `hip` to point `foot` (indices into tree.points()); the hip's body
/// must carry the foot's (lie on its path to the root).
VirtualLeg virtual_leg(const Tree& tree, const TreeKinematics& k, int hip, int foot);

/// A one-sided limit g(q) >= 0 and its constraint row dg/dq.
struct UnilateralLimit {
  /// The distance to the limit (flexion minus the limit), rad; negative past it.
  double gap = 0.0;
  /// dg/dq: the row a unilateral constraint on it adds.
  TreeRow row;
};

/// The knee limit of leg `leg` (0 or 1) of an articulated tree's state `q`.
UnilateralLimit knee_limit(const ArticulatedLeg& leg_params, const TreeVec& q, int leg);

}  // namespace biped
