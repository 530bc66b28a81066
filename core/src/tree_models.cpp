#include "biped/tree_models.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <sstream>

namespace biped {
namespace {

using Eigen::Vector2d;

// the floating base: massless x and z slides in W
void add_base(std::vector<TreeBody>& bodies) {
  bodies.push_back({"slide_x", -1, TreeJoint::prismatic({1.0, 0.0}), Vector2d::Zero(), 0.0, Vector2d::Zero(), 0.0});
  bodies.push_back({"slide_z", 0, TreeJoint::prismatic({0.0, 1.0}), Vector2d::Zero(), 0.0, Vector2d::Zero(), 0.0});
}

void add_torso(std::vector<TreeBody>& bodies, const ModelParams& p) {
  bodies.push_back({"torso", 1, TreeJoint::revolute(), Vector2d::Zero(), p.torso_mass,
                    Vector2d(0.0, p.torso_cm_distance), p.torso_inertia});
}

void require_fraction(const char* field, double value, double hi) {
  if (!(std::isfinite(value) && value > 0.0 && value <= hi)) {
    std::ostringstream msg;
    msg << "must be a finite number in (0, " << hi << "], got " << value;
    throw InvalidParameter(field, msg.str());
  }
}

}  // namespace

Tree telescoping_tree(const Model& model) {
  const ModelParams& p = model.params();
  std::vector<TreeBody> bodies;
  add_base(bodies);
  add_torso(bodies, p);
  for (int leg = 0; leg < 2; ++leg) {
    bodies.push_back({"leg_" + std::to_string(leg), 2, TreeJoint::revolute(), Vector2d::Zero(), p.leg_mass,
                      Vector2d(0.0, -p.leg_cm_distance), p.leg_inertia});
  }
  for (int leg = 0; leg < 2; ++leg) {
    bodies.push_back({"foot_" + std::to_string(leg), 3 + leg, TreeJoint::prismatic({0.0, -1.0}), Vector2d::Zero(),
                      p.foot_mass, Vector2d::Zero(), 0.0});
  }
  std::vector<TreePoint> points = {{"hip", 2, Vector2d::Zero()},
                                   {"foot_0", 5, Vector2d::Zero()},
                                   {"foot_1", 6, Vector2d::Zero()}};
  return Tree(std::move(bodies), std::move(points), p.gravity);
}

MatQ telescoping_map() {
  MatQ t = MatQ::Identity();
  t(kAngle0, kTreePitch) = 1.0;
  t(kAngle1, kTreePitch) = 1.0;
  return t;
}

VecQ telescoping_from_tree(const TreeVec& q_tree) {
  VecQ q = q_tree.head<kDof>();
  q[kAngle0] += q_tree[kTreePitch];
  q[kAngle1] += q_tree[kTreePitch];
  return q;
}

TreeVec tree_from_telescoping(const VecQ& q_closed) {
  TreeVec q = q_closed;
  q[kTreeHip0] -= q_closed[kPitch];
  q[kTreeHip1] -= q_closed[kPitch];
  return q;
}

ArticulatedSegments articulated_segments(const Model& model, const ArticulatedLeg& leg) {
  require_fraction("thigh_mass_fraction", leg.thigh_mass_fraction, 1.0);
  require_fraction("shank_mass_fraction", leg.shank_mass_fraction, 1.0);
  require_fraction("thigh_length_fraction", leg.thigh_length_fraction, 1.0);
  require_fraction("shank_length_fraction", leg.shank_length_fraction, 1.0);
  require_fraction("thigh_cm_fraction", leg.thigh_cm_fraction, 1.0);
  require_fraction("shank_cm_fraction", leg.shank_cm_fraction, 1.0);
  require_fraction("thigh_gyration_fraction", leg.thigh_gyration_fraction, 1.0);
  require_fraction("shank_gyration_fraction", leg.shank_gyration_fraction, 1.0);
  if (!(std::isfinite(leg.min_knee_flexion) && leg.min_knee_flexion >= 0.0)) {
    throw InvalidParameter("min_knee_flexion", "must be finite and >= 0");
  }
  if (!(leg.nominal_knee_flexion > leg.min_knee_flexion)) {
    throw InvalidParameter("nominal_knee_flexion", "must be above min_knee_flexion");
  }
  if (!(leg.max_knee_flexion > leg.nominal_knee_flexion && leg.max_knee_flexion < M_PI)) {
    throw InvalidParameter("max_knee_flexion", "must lie between nominal_knee_flexion and pi");
  }
  const ModelParams& p = model.params();
  ArticulatedSegments s;
  const double mass_sum = leg.thigh_mass_fraction + leg.shank_mass_fraction;
  s.thigh_mass = p.leg_mass * leg.thigh_mass_fraction / mass_sum;
  s.shank_mass = p.leg_mass * leg.shank_mass_fraction / mass_sum;
  // the thigh and the shank at the nominal flexion, with the lengths' ratio, span the nominal leg
  const double a = leg.thigh_length_fraction, b = leg.shank_length_fraction;
  const double scale =
      p.nominal_leg_length / std::sqrt(a * a + b * b + 2.0 * a * b * std::cos(leg.nominal_knee_flexion));
  s.thigh_length = scale * a;
  s.shank_length = scale * b;
  s.thigh_cm = leg.thigh_cm_fraction * s.thigh_length;
  s.shank_cm = leg.shank_cm_fraction * s.shank_length;
  const double rt = leg.thigh_gyration_fraction * s.thigh_length;
  const double rs = leg.shank_gyration_fraction * s.shank_length;
  s.thigh_inertia = s.thigh_mass * rt * rt;
  s.shank_inertia = s.shank_mass * rs * rs;
  s.foot_mass = p.foot_mass;
  return s;
}

Tree articulated_tree(const Model& model, const ArticulatedLeg& leg) {
  const ArticulatedSegments s = articulated_segments(model, leg);
  // the shank body carries the foot's point mass at its end
  const double shank_mass = s.shank_mass + s.foot_mass;
  const double shank_com = (s.shank_mass * s.shank_cm + s.foot_mass * s.shank_length) / shank_mass;
  const double shank_inertia = s.shank_inertia + s.shank_mass * (s.shank_cm - shank_com) * (s.shank_cm - shank_com) +
                               s.foot_mass * (s.shank_length - shank_com) * (s.shank_length - shank_com);
  std::vector<TreeBody> bodies;
  add_base(bodies);
  add_torso(bodies, model.params());
  for (int i = 0; i < 2; ++i) {
    bodies.push_back({"thigh_" + std::to_string(i), 2, TreeJoint::revolute(), Vector2d::Zero(), s.thigh_mass,
                      Vector2d(0.0, -s.thigh_cm), s.thigh_inertia});
  }
  for (int i = 0; i < 2; ++i) {
    // knee flexion turns the shank clockwise: the foot goes back, the knee points forward
    bodies.push_back({"shank_" + std::to_string(i), 3 + i, TreeJoint::revolute(-1.0), Vector2d(0.0, -s.thigh_length),
                      shank_mass, Vector2d(0.0, -shank_com), shank_inertia});
  }
  std::vector<TreePoint> points = {{"hip", 2, Vector2d::Zero()},
                                   {"knee_0", 5, Vector2d::Zero()},
                                   {"knee_1", 6, Vector2d::Zero()},
                                   {"foot_0", 5, Vector2d(0.0, -s.shank_length)},
                                   {"foot_1", 6, Vector2d(0.0, -s.shank_length)}};
  return Tree(std::move(bodies), std::move(points), model.params().gravity);
}

double knee_flexion_for_length(const ArticulatedSegments& s, double length) {
  const double a = s.thigh_length, b = s.shank_length;
  const double c = (length * length - a * a - b * b) / (2.0 * a * b);
  return std::acos(std::clamp(c, -1.0, 1.0));
}

VirtualLeg virtual_leg(const Tree& tree, const TreeKinematics& k, int hip, int foot) {
  const Vector2d p_foot = point_position(tree, k, foot);
  const Vector2d d = p_foot - point_position(tree, k, hip);
  VirtualLeg v;
  v.length = d.norm();
  v.angle = std::atan2(d.x(), -d.y());
  v.jacobian.setZero(2, k.n);
  // d(foot - hip)/dq in one walk from the foot: a body that carries the hip too moves both
  // points alike (a slide not at all, a hinge turns d with it), any other moves the foot alone
  const int hip_body = tree.point(hip).body;
  assert(tree.supports(hip_body, tree.point(foot).body));  // the hip's body carries the leg
  const double inv_l = 1.0 / v.length, inv_l2 = inv_l * inv_l;
  for (int b = tree.point(foot).body; b >= 0; b = tree.parent(b)) {
    const auto ub = static_cast<std::size_t>(b);
    const double sign = tree.constants(b).revolute_sign;
    double jx = 0.0, jz = 0.0;
    if (tree.supports(b, hip_body)) {
      jx = -sign * d.y();
      jz = sign * d.x();
    } else {
      jx = -sign * (p_foot.y() - k.origin[ub].y()) + k.axis[ub].x();
      jz = sign * (p_foot.x() - k.origin[ub].x()) + k.axis[ub].y();
    }
    v.jacobian(0, b) = (-d.y() * jx + d.x() * jz) * inv_l2;
    v.jacobian(1, b) = (d.x() * jx + d.y() * jz) * inv_l;
  }
  return v;
}

UnilateralLimit knee_limit(const ArticulatedLeg& leg_params, const TreeVec& q, int leg) {
  UnilateralLimit out;
  const int i = tree_leg_index(leg);
  out.gap = q[i] - leg_params.min_knee_flexion;
  out.row = TreeRow::Zero(1, q.size());
  out.row[i] = 1.0;
  return out;
}

}  // namespace biped
