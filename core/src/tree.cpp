#include "biped/tree.hpp"

#include <cassert>
#include <cmath>
#include <limits>
#include <sstream>

#include "biped/dynamics.hpp"

namespace biped {
namespace {

using Eigen::Vector2d;

// a vector turned a quarter counter-clockwise: omega x r for an angular velocity omega = 1
inline Vector2d perp(const Vector2d& r) { return {-r.y(), r.x()}; }
// the plane's normal component of a x b
inline double cross(const Vector2d& a, const Vector2d& b) { return a.x() * b.y() - a.y() * b.x(); }
inline Vector2d rotate(double c, double s, const Vector2d& r) {
  return {c * r.x() - s * r.y(), s * r.x() + c * r.y()};
}

[[noreturn]] void refuse(const std::string& what, const std::string& message) {
  throw InvalidParameter(what, message);
}

}  // namespace

Tree::Tree(std::vector<TreeBody> bodies, std::vector<TreePoint> points, double gravity)
    : bodies_(std::move(bodies)), points_(std::move(points)), gravity_(gravity) {
  if (bodies_.empty() || bodies_.size() > static_cast<std::size_t>(kMaxTreeDof)) {
    std::ostringstream msg;
    msg << "a tree has 1 to " << kMaxTreeDof << " bodies, got " << bodies_.size();
    refuse("bodies", msg.str());
  }
  if (!(std::isfinite(gravity_) && gravity_ >= 0.0)) refuse("gravity", "must be finite and >= 0");
  for (int i = 0; i < dof(); ++i) {
    const TreeBody& b = body(i);
    const std::string name = "body " + b.name;
    if (b.parent < -1 || b.parent >= i) refuse(name, "its parent must be listed before it (or be -1, the world)");
    if (body_index(b.name) != i) refuse(name, "names must be unique");
    if (!(std::isfinite(b.mass) && b.mass >= 0.0)) refuse(name, "mass must be finite and >= 0");
    if (!(std::isfinite(b.inertia) && b.inertia >= 0.0)) refuse(name, "inertia must be finite and >= 0");
    if (!b.joint_position.allFinite() || !b.com.allFinite()) refuse(name, "positions must be finite");
    if (b.joint.type == JointType::kRevolute) {
      if (b.joint.sign != 1.0 && b.joint.sign != -1.0) refuse(name, "a revolute joint's sign is +1 or -1");
    } else if (!(std::abs(b.joint.axis.norm() - 1.0) < 1e-12)) {
      refuse(name, "a prismatic joint's axis must be a unit vector");
    }
    total_mass_ += b.mass;
    parents_[static_cast<std::size_t>(i)] = b.parent;
    TreeBodyConstants& d = constants_[static_cast<std::size_t>(i)];
    const bool revolute = b.joint.type == JointType::kRevolute;
    d.revolute_sign = revolute ? b.joint.sign : 0.0;
    d.axis_x = revolute ? 0.0 : b.joint.axis.x();
    d.axis_z = revolute ? 0.0 : b.joint.axis.y();
    d.joint_x = b.joint_position.x();
    d.joint_z = b.joint_position.y();
    d.mass = b.mass;
    d.com_x = b.com.x();
    d.com_z = b.com.y();
    d.mass_com_x = b.mass * b.com.x();
    d.mass_com_z = b.mass * b.com.y();
    d.inertia_about_origin = b.inertia + b.mass * b.com.squaredNorm();
  }
  if (!(total_mass_ > 0.0)) refuse("bodies", "the total mass must be positive");
  biped_shape_ = dof() == 7;
  for (int i = 0; i < dof() && biped_shape_; ++i) {
    biped_shape_ = parents_[static_cast<std::size_t>(i)] == (i < 3 ? i - 1 : i < 5 ? 2 : i - 2);
  }
  for (std::size_t i = 0; i < points_.size(); ++i) {
    const TreePoint& p = points_[i];
    if (p.body < 0 || p.body >= dof()) refuse("point " + p.name, "must be on one of the tree's bodies");
    if (!p.position.allFinite()) refuse("point " + p.name, "position must be finite");
    for (std::size_t k = 0; k < i; ++k) {
      if (points_[k].name == p.name) refuse("point " + p.name, "names must be unique");
    }
  }
}

int Tree::body_index(std::string_view name) const noexcept {
  for (int i = 0; i < dof(); ++i) {
    if (body(i).name == name) return i;
  }
  return -1;
}

int Tree::point_index(std::string_view name) const {
  for (std::size_t i = 0; i < points_.size(); ++i) {
    if (points_[i].name == name) return static_cast<int>(i);
  }
  throw InvalidParameter("point " + std::string(name), "the tree has no such point");
}

bool Tree::supports(int ancestor, int b) const noexcept {
  for (; b >= 0; b = parent(b)) {
    if (b == ancestor) return true;
  }
  return false;
}

TreeKinematics forward_kinematics(const Tree& tree, const TreeVec& q, const TreeVec& qd) {
  // Written in scalars: vectors assembled from two scalar stores and read back as one pair stall
  // store forwarding, which cost more than the arithmetic here.
  TreeKinematics k;
  k.n = tree.dof();
  for (int i = 0; i < k.n; ++i) {
    const TreeBodyConstants& b = tree.constants(i);
    const int parent = tree.parent(i);
    const auto ui = static_cast<std::size_t>(i);
    // the parent's state; the world is at rest with zero angle
    double angle = 0.0, c = 1.0, s = 0.0, omega = 0.0, alpha = 0.0;
    double ox = 0.0, oz = 0.0, vx = 0.0, vz = 0.0, ax = 0.0, az = 0.0;
    if (parent >= 0) {
      const auto up = static_cast<std::size_t>(parent);
      angle = k.angle[up];
      c = k.cos_angle[up];
      s = k.sin_angle[up];
      omega = k.omega[up];
      alpha = k.alpha_bias[up];
      ox = k.origin[up].x(), oz = k.origin[up].y();
      vx = k.velocity[up].x(), vz = k.velocity[up].y();
      ax = k.accel_bias[up].x(), az = k.accel_bias[up].y();
    }
    // parent origin to this origin, in W
    double dx = c * b.joint_x - s * b.joint_z;
    double dz = s * b.joint_x + c * b.joint_z;
    double ux = 0.0, uz = 0.0;
    if (b.revolute_sign != 0.0) {
      vx -= omega * dz;
      vz += omega * dx;
      ax += -alpha * dz - omega * omega * dx;
      az += alpha * dx - omega * omega * dz;
      angle += b.revolute_sign * q[i];
      sin_cos(angle, s, c);
      omega += b.revolute_sign * qd[i];
    } else {
      ux = c * b.axis_x - s * b.axis_z;
      uz = s * b.axis_x + c * b.axis_z;
      dx += q[i] * ux;
      dz += q[i] * uz;
      vx += -omega * dz + qd[i] * ux;
      vz += omega * dx + qd[i] * uz;
      // the slide's Coriolis term 2 omega x u qd beside the parent's point acceleration
      const double coriolis = 2.0 * omega * qd[i];
      ax += -alpha * dz - omega * omega * dx - coriolis * uz;
      az += alpha * dx - omega * omega * dz + coriolis * ux;
    }
    ox += dx;
    oz += dz;
    k.angle[ui] = angle;
    k.cos_angle[ui] = c;
    k.sin_angle[ui] = s;
    k.omega[ui] = omega;
    k.alpha_bias[ui] = alpha;
    k.axis[ui].x() = ux, k.axis[ui].y() = uz;
    k.origin[ui].x() = ox, k.origin[ui].y() = oz;
    k.velocity[ui].x() = vx, k.velocity[ui].y() = vz;
    k.accel_bias[ui].x() = ax, k.accel_bias[ui].y() = az;
    k.com[ui].x() = ox + c * b.com_x - s * b.com_z;
    k.com[ui].y() = oz + s * b.com_x + c * b.com_z;
  }
  return k;
}

namespace {

// S_j^T (n, f): the generalised force a spatial force (moment n about body j's origin, force f)
// puts on j's coordinate; without a branch, as a revolute joint has a zero axis and a prismatic
// one a zero sign
inline double project(const Tree& tree, const TreeKinematics& k, int j, double n, double fx, double fz) {
  const auto uj = static_cast<std::size_t>(j);
  return tree.constants(j).revolute_sign * n + k.axis[uj].x() * fx + k.axis[uj].y() * fz;
}

// m (c - o) of body i, in W
inline void first_moment(const Tree& tree, const TreeKinematics& k, int i, double& hx, double& hz) {
  const TreeBodyConstants& b = tree.constants(i);
  const auto ui = static_cast<std::size_t>(i);
  const double c = k.cos_angle[ui], s = k.sin_angle[ui];
  hx = c * b.mass_com_x - s * b.mass_com_z;
  hz = s * b.mass_com_x + c * b.mass_com_z;
}

}  // namespace

TreeMat mass_matrix(const Tree& tree, const TreeKinematics& k) {
  const int n = k.n;
  // composite bodies referred to each body's origin: mass, first moment sum m (c - o) and
  // rotational inertia about the origin (in scalars, as forward_kinematics)
  std::array<double, kMaxTreeDof> mass, inertia, hx, hz;  // entries [0, n) are written first
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    mass[ui] = tree.constants(i).mass;
    inertia[ui] = tree.constants(i).inertia_about_origin;
    first_moment(tree, k, i, hx[ui], hz[ui]);
  }
  for (int i = n - 1; i >= 0; --i) {
    const int p = tree.parent(i);
    if (p < 0) continue;
    const auto ui = static_cast<std::size_t>(i), up = static_cast<std::size_t>(p);
    const double dx = k.origin[ui].x() - k.origin[up].x(), dz = k.origin[ui].y() - k.origin[up].y();
    // parallel axes from the child's origin to the parent's
    inertia[up] += inertia[ui] + 2.0 * (dx * hx[ui] + dz * hz[ui]) + mass[ui] * (dx * dx + dz * dz);
    hx[up] += hx[ui] + mass[ui] * dx;
    hz[up] += hz[ui] + mass[ui] * dz;
    mass[up] += mass[ui];
  }
  TreeMat m(n, n);
  m.setZero();
  double* const md = m.data();  // column-major, n rows
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const double sign = tree.constants(i).revolute_sign;
    const double ux = k.axis[ui].x(), uz = k.axis[ui].y();
    // the momentum (moment about the origin, force) of composite i moving with joint i at unit
    // rate (one of the two terms of each is zero), then moved to each ancestor's origin and
    // projected on its joint
    double mom = sign * inertia[ui] + (hx[ui] * uz - hz[ui] * ux);
    const double fx = -sign * hz[ui] + mass[ui] * ux;
    const double fz = sign * hx[ui] + mass[ui] * uz;
    md[i + i * n] = project(tree, k, i, mom, fx, fz);
    for (int j = i, p = tree.parent(i); p >= 0; j = p, p = tree.parent(p)) {
      const auto uj = static_cast<std::size_t>(j), up = static_cast<std::size_t>(p);
      const double dx = k.origin[uj].x() - k.origin[up].x(), dz = k.origin[uj].y() - k.origin[up].y();
      mom += dx * fz - dz * fx;
      md[i + p * n] = md[p + i * n] = project(tree, k, p, mom, fx, fz);
    }
  }
  return m;
}

TreeVec bias_forces(const Tree& tree, const TreeKinematics& k) {
  const int n = k.n;
  const double lift = tree.gravity();  // gravity as an upward acceleration of the world
  // each body's force m a_com and moment about its origin I_o alpha + m (c - o) x (a_o + lift)
  // (the centripetal part of a_com is along c - o and has no moment)
  std::array<double, kMaxTreeDof> moment, fx, fz;  // entries [0, n) are written first
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const TreeBodyConstants& b = tree.constants(i);
    double hx, hz;
    first_moment(tree, k, i, hx, hz);
    const double w2 = k.omega[ui] * k.omega[ui], alpha = k.alpha_bias[ui];
    const double ax = k.accel_bias[ui].x(), az = k.accel_bias[ui].y() + lift;
    fx[ui] = b.mass * ax - alpha * hz - w2 * hx;
    fz[ui] = b.mass * az + alpha * hx - w2 * hz;
    moment[ui] = b.inertia_about_origin * alpha + (hx * az - hz * ax);
  }
  TreeVec h(n);
  for (int i = n - 1; i >= 0; --i) {
    const auto ui = static_cast<std::size_t>(i);
    h[i] = project(tree, k, i, moment[ui], fx[ui], fz[ui]);
    const int p = tree.parent(i);
    if (p < 0) continue;
    const auto up = static_cast<std::size_t>(p);
    const double dx = k.origin[ui].x() - k.origin[up].x(), dz = k.origin[ui].y() - k.origin[up].y();
    moment[up] += moment[ui] + (dx * fz[ui] - dz * fx[ui]);
    fx[up] += fx[ui];
    fz[up] += fz[ui];
  }
  return h;
}

namespace {

// the point's offset from its body's origin, in W
Vector2d point_offset(const Tree& tree, const TreeKinematics& k, int point) {
  const TreePoint& pt = tree.point(point);
  const auto ub = static_cast<std::size_t>(pt.body);
  return rotate(k.cos_angle[ub], k.sin_angle[ub], pt.position);
}

}  // namespace

Vector2d point_position(const Tree& tree, const TreeKinematics& k, int point) {
  return k.origin[static_cast<std::size_t>(tree.point(point).body)] + point_offset(tree, k, point);
}

Vector2d point_velocity(const Tree& tree, const TreeKinematics& k, int point) {
  const auto ub = static_cast<std::size_t>(tree.point(point).body);
  return k.velocity[ub] + k.omega[ub] * perp(point_offset(tree, k, point));
}

PointJacobian point_jacobian(const Tree& tree, const TreeKinematics& k, int point) {
  const Vector2d p = point_position(tree, k, point);
  PointJacobian j(2, k.n);
  j.setZero();
  for (int b = tree.point(point).body; b >= 0; b = tree.parent(b)) {
    const auto ub = static_cast<std::size_t>(b);
    const double sign = tree.constants(b).revolute_sign;
    j(0, b) = -sign * (p.y() - k.origin[ub].y()) + k.axis[ub].x();
    j(1, b) = sign * (p.x() - k.origin[ub].x()) + k.axis[ub].y();
  }
  return j;
}

Vector2d point_bias_acceleration(const Tree& tree, const TreeKinematics& k, int point) {
  const auto ub = static_cast<std::size_t>(tree.point(point).body);
  const Vector2d d = point_offset(tree, k, point);
  const double w = k.omega[ub];
  return k.accel_bias[ub] + k.alpha_bias[ub] * perp(d) - w * w * d;
}

namespace {

Vector2d com_velocity(const TreeKinematics& k, std::size_t i) {
  return k.velocity[i] + k.omega[i] * perp(k.com[i] - k.origin[i]);
}

}  // namespace

Vector2d cm_position(const Tree& tree, const TreeKinematics& k) {
  Vector2d sum = Vector2d::Zero();
  for (int i = 0; i < k.n; ++i) sum += tree.body(i).mass * k.com[static_cast<std::size_t>(i)];
  return sum / tree.total_mass();
}

Vector2d cm_velocity(const Tree& tree, const TreeKinematics& k) {
  Vector2d sum = Vector2d::Zero();
  for (int i = 0; i < k.n; ++i) sum += tree.body(i).mass * com_velocity(k, static_cast<std::size_t>(i));
  return sum / tree.total_mass();
}

double kinetic_energy(const Tree& tree, const TreeKinematics& k) {
  double t = 0.0;
  for (int i = 0; i < k.n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const TreeBody& b = tree.body(i);
    t += b.mass * com_velocity(k, ui).squaredNorm() + b.inertia * k.omega[ui] * k.omega[ui];
  }
  return 0.5 * t;
}

double potential_energy(const Tree& tree, const TreeKinematics& k) {
  return tree.total_mass() * tree.gravity() * cm_position(tree, k).y();
}

double angular_momentum_about_cm(const Tree& tree, const TreeKinematics& k) {
  const Vector2d c = cm_position(tree, k);
  const Vector2d vc = cm_velocity(tree, k);
  double l = 0.0;
  for (int i = 0; i < k.n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const TreeBody& b = tree.body(i);
    l += b.inertia * k.omega[ui] + b.mass * cross(k.com[ui] - c, com_velocity(k, ui) - vc);
  }
  return l;
}

namespace {

// The shape of a tree the algorithms walk: its size and each body's parent. Both biped models
// (telescoping and articulated) have one shape, a floating base (x, z, pitch) carrying two legs
// of two bodies each; with that shape known when compiling, every walk towards the root unrolls
// and its parents are constants (biped_shape below), any other tree is walked from its data.
struct RuntimeShape {
  const Tree* tree;
  int size() const noexcept { return tree->dof(); }
  int parent(int i) const noexcept { return tree->parent(i); }
};

constexpr std::array<int, 7> kBipedParents{-1, 0, 1, 2, 2, 3, 4};
struct BipedShape {
  static constexpr int size() noexcept { return 7; }
  static constexpr int parent(int i) noexcept { return kBipedParents[static_cast<std::size_t>(i)]; }
};

// M = L^T D L in place, L unit lower triangular with the tree's sparsity (an entry (i, j) only
// where j is i's ancestor, so no fill-in): Featherstone's LTDL factorisation, "Rigid Body
// Dynamics Algorithms" (2008), Table 6.3. Keeps 1 / D. Returns false when a pivot is not
// positive.
// (the matrix is column-major with `stride` rows of storage: entry (r, c) at a[r + c * stride])
template <class Shape>
bool factor_ltdl(const Shape& tree, int n, double* a, int stride, std::array<double, kMaxTreeDof>& pivot_inv) {
  for (int k = n - 1; k >= 0; --k) {
    const double pivot = a[k + k * stride];
    if (!(pivot > 0.0)) return false;
    const double inv = 1.0 / pivot;
    pivot_inv[static_cast<std::size_t>(k)] = inv;
    for (int i = tree.parent(k); i >= 0; i = tree.parent(i)) {
      const double l = a[k + i * stride] * inv;
      for (int j = i; j >= 0; j = tree.parent(j)) a[i + j * stride] -= l * a[k + j * stride];
      a[k + i * stride] = l;
    }
  }
  return true;
}

// x_c = M^-1 x_c for `Columns` right-hand sides at once, from the factors
template <int Columns, class Shape>
void solve_ltdl(const Shape& tree, int n, const double* a, int stride, const std::array<double, kMaxTreeDof>& pivot_inv,
                std::array<std::array<double, kMaxTreeDof>, Columns>& x) {
  for (int i = n - 1; i >= 0; --i) {
    const auto ui = static_cast<std::size_t>(i);
    for (int j = tree.parent(i); j >= 0; j = tree.parent(j)) {
      const double l = a[i + j * stride];
      const auto uj = static_cast<std::size_t>(j);
      for (auto& col : x) col[uj] -= l * col[ui];
    }
  }
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    for (auto& col : x) col[ui] *= pivot_inv[ui];
  }
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    for (int j = tree.parent(i); j >= 0; j = tree.parent(j)) {
      const double l = a[i + j * stride];
      const auto uj = static_cast<std::size_t>(j);
      for (auto& col : x) col[ui] -= l * col[uj];
    }
  }
}

// the pinned point's force and the accelerations from x = (M^-1 rhs, M^-1 J^T): the point's
// inverse apparent mass W = J M^-1 J^T, its free acceleration J a0 + Jdot qd, f = -W^-1 (J a0 +
// Jdot qd) and qdd = a0 + M^-1 J^T f; j0, j1 are J's rows
void pin(int n, const std::array<std::array<double, kMaxTreeDof>, 3>& x, const double* j0, const double* j1,
         double jdot_x, double jdot_z, PinnedAccel& out) {
  double w00 = 0.0, w01 = 0.0, w10 = 0.0, w11 = 0.0, b0 = jdot_x, b1 = jdot_z;
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    w00 += j0[i] * x[1][ui];
    w01 += j0[i] * x[2][ui];
    w10 += j1[i] * x[1][ui];
    w11 += j1[i] * x[2][ui];
    b0 += j0[i] * x[0][ui];
    b1 += j1[i] * x[0][ui];
  }
  const double det_inv = 1.0 / (w00 * w11 - w01 * w10);
  const double f0 = -(w11 * b0 - w01 * b1) * det_inv;
  const double f1 = -(w00 * b1 - w10 * b0) * det_inv;
  out.force = Vector2d(f0, f1);
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    out.qdd[i] = x[0][ui] + x[1][ui] * f0 + x[2][ui] * f1;
  }
}

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

}  // namespace

TreeVec solve_free(const Tree& tree, const TreeMat& m, const TreeVec& rhs) {
  const int n = static_cast<int>(m.rows());
  TreeMat h = m;
  std::array<double, kMaxTreeDof> pivot_inv;
  TreeVec out(n);
  if (!factor_ltdl(tree, n, h.data(), n, pivot_inv)) {
    out.setConstant(kNaN);
    return out;
  }
  std::array<std::array<double, kMaxTreeDof>, 1> x;
  for (int i = 0; i < n; ++i) x[0][static_cast<std::size_t>(i)] = rhs[i];
  solve_ltdl<1>(tree, n, h.data(), n, pivot_inv, x);
  for (int i = 0; i < n; ++i) out[i] = x[0][static_cast<std::size_t>(i)];
  return out;
}

PinnedAccel solve_pinned(const Tree& tree, const TreeMat& m, const TreeVec& rhs, const PointJacobian& j,
                         const Vector2d& jdot_qd) {
  const int n = static_cast<int>(m.rows());
  PinnedAccel out;
  out.qdd.resize(n);
  TreeMat h = m;
  std::array<double, kMaxTreeDof> pivot_inv;
  if (!factor_ltdl(tree, n, h.data(), n, pivot_inv)) {
    out.qdd.setConstant(kNaN);
    out.force.setConstant(kNaN);
    return out;
  }
  // a0 = M^-1 rhs and y = M^-1 J^T in one sweep over the factors
  std::array<std::array<double, kMaxTreeDof>, 3> x;
  std::array<double, kMaxTreeDof> j0, j1;
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    x[0][ui] = rhs[i];
    x[1][ui] = j0[ui] = j(0, i);
    x[2][ui] = j1[ui] = j(1, i);
  }
  solve_ltdl<3>(tree, n, h.data(), n, pivot_inv, x);
  pin(n, x, j0.data(), j1.data(), jdot_qd.x(), jdot_qd.y(), out);
  return out;
}

void TreeConstraints::add_point(int point, int first, int axes) noexcept {
  for (int axis = first; axis < first + axes; ++axis) {
    assert(count < kMaxTreeConstraintRows && (axis == 0 || axis == 1));
    rows[static_cast<std::size_t>(count++)] = {point, axis, 0};
  }
}

void TreeConstraints::add_coordinate(int coordinate) noexcept {
  assert(count < kMaxTreeConstraintRows);
  rows[static_cast<std::size_t>(count++)] = {-1, 0, coordinate};
}

namespace {

using Column = std::array<double, kMaxTreeDof>;

// x = M^-1 (rhs, J^T) in one sweep over the factors, then the rows' forces f = -W^-1 (J a0 +
// Jdot qd), W = J M^-1 J^T (by Cholesky: W is symmetric positive definite for independent
// rows), and qdd = a0 + M^-1 J^T f
template <int Rows, class Shape>
void solve_with_rows(const Shape& shape, int n, const double* a, const Column& pivot_inv, const Column& rhs,
                     const std::array<Column, kMaxTreeConstraintRows>& j, const std::array<double, kMaxTreeConstraintRows>& jdot_qd,
                     ConstrainedAccel& out) {
  std::array<Column, 1 + Rows> x;
  x[0] = rhs;
  for (int r = 0; r < Rows; ++r) x[static_cast<std::size_t>(1 + r)] = j[static_cast<std::size_t>(r)];
  solve_ltdl<1 + Rows>(shape, n, a, kMaxTreeDof, pivot_inv, x);
  if constexpr (Rows == 0) {
    for (int i = 0; i < n; ++i) out.qdd[i] = x[0][static_cast<std::size_t>(i)];
  } else {
    double w[Rows][Rows], b[Rows];
    for (int r = 0; r < Rows; ++r) {
      const Column& jr = j[static_cast<std::size_t>(r)];
      double br = jdot_qd[static_cast<std::size_t>(r)];
      for (int i = 0; i < n; ++i) br += jr[static_cast<std::size_t>(i)] * x[0][static_cast<std::size_t>(i)];
      b[r] = -br;
      for (int c = 0; c <= r; ++c) {
        const Column& y = x[static_cast<std::size_t>(1 + c)];
        double wrc = 0.0;
        for (int i = 0; i < n; ++i) wrc += jr[static_cast<std::size_t>(i)] * y[static_cast<std::size_t>(i)];
        w[r][c] = wrc;
      }
    }
    // W = L L^T in place (lower triangle), then L L^T f = b
    for (int c = 0; c < Rows; ++c) {
      double d = w[c][c];
      for (int k = 0; k < c; ++k) d -= w[c][k] * w[c][k];
      if (!(d > 0.0)) {
        for (int i = 0; i < n; ++i) out.qdd[i] = kNaN;
        out.force.fill(kNaN);
        return;
      }
      d = std::sqrt(d);
      w[c][c] = d;
      for (int r = c + 1; r < Rows; ++r) {
        double v = w[r][c];
        for (int k = 0; k < c; ++k) v -= w[r][k] * w[c][k];
        w[r][c] = v / d;
      }
    }
    double f[Rows];
    for (int r = 0; r < Rows; ++r) {
      double v = b[r];
      for (int k = 0; k < r; ++k) v -= w[r][k] * f[k];
      f[r] = v / w[r][r];
    }
    for (int r = Rows - 1; r >= 0; --r) {
      double v = f[r];
      for (int k = r + 1; k < Rows; ++k) v -= w[k][r] * f[k];
      f[r] = v / w[r][r];
    }
    for (int i = 0; i < n; ++i) {
      const auto ui = static_cast<std::size_t>(i);
      double v = x[0][ui];
      for (int r = 0; r < Rows; ++r) v += x[static_cast<std::size_t>(1 + r)][ui] * f[r];
      out.qdd[i] = v;
    }
    for (int r = 0; r < Rows; ++r) out.force[static_cast<std::size_t>(r)] = f[r];
  }
}

}  // namespace

namespace {

// The pass in and the KKT solve of constrained_dynamics (`velocity` null) or of
// constrained_impulse (`velocity` the velocity before the impulse; tau unread): from the
// kinematics' record each body's own inertia about its origin and its inertial force (as
// bias_forces), then the composite bodies (CRBA) and the transmitted forces (RNEA) carried
// towards the root together, M's lower triangle, its factorisation along the tree, and one sweep
// for every right-hand side.
template <class Shape>
ConstrainedAccel kkt(const Tree& tree, const Shape& shape, const TreeKinematics& k, const TreeVec& tau, const TreeConstraints& constraints,
                     const TreeVec* velocity) {
  const int n = shape.size();
  assert(n == k.n);
  constexpr int kS = kMaxTreeDof;
  const double lift = tree.gravity();  // gravity as an upward acceleration of the world
  Column mass, inertia, hx, hz, fx, fz, moment, px, pz, rhs;
  for (int i = 0; i < n; ++i) {
    const TreeBodyConstants& b = tree.constants(i);
    const auto ui = static_cast<std::size_t>(i);
    const double c = k.cos_angle[ui], s = k.sin_angle[ui];
    const double hxi = c * b.mass_com_x - s * b.mass_com_z;
    const double hzi = s * b.mass_com_x + c * b.mass_com_z;
    const double w2 = k.omega[ui] * k.omega[ui], al = k.alpha_bias[ui];
    const double axi = k.accel_bias[ui].x(), azi = k.accel_bias[ui].y() + lift;
    mass[ui] = b.mass, inertia[ui] = b.inertia_about_origin, hx[ui] = hxi, hz[ui] = hzi;
    fx[ui] = b.mass * axi - al * hzi - w2 * hxi;
    fz[ui] = b.mass * azi + al * hxi - w2 * hzi;
    moment[ui] = b.inertia_about_origin * al + (hxi * azi - hzi * axi);
    const int p = shape.parent(i);
    if (p >= 0) {
      const auto up = static_cast<std::size_t>(p);
      px[ui] = k.origin[ui].x() - k.origin[up].x();
      pz[ui] = k.origin[ui].y() - k.origin[up].y();
    } else {
      px[ui] = pz[ui] = 0.0;
    }
  }
  for (int i = n - 1; i >= 0; --i) {
    const auto ui = static_cast<std::size_t>(i);
    rhs[ui] = velocity != nullptr ? 0.0
                                  : tau[i] - (tree.constants(i).revolute_sign * moment[ui] +
                                              k.axis[ui].x() * fx[ui] + k.axis[ui].y() * fz[ui]);
    const int p = shape.parent(i);
    if (p < 0) continue;
    const auto up = static_cast<std::size_t>(p);
    const double dx = px[ui], dz = pz[ui];
    moment[up] += moment[ui] + (dx * fz[ui] - dz * fx[ui]);
    fx[up] += fx[ui];
    fz[up] += fz[ui];
    inertia[up] += inertia[ui] + 2.0 * (dx * hx[ui] + dz * hz[ui]) + mass[ui] * (dx * dx + dz * dz);
    hx[up] += hx[ui] + mass[ui] * dx;
    hz[up] += hz[ui] + mass[ui] * dz;
    mass[up] += mass[ui];
  }
  // M's lower triangle (entries (i, ancestor of i)), as mass_matrix does
  std::array<double, kS * kS> a;
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const double sign = tree.constants(i).revolute_sign;
    const double uxi = k.axis[ui].x(), uzi = k.axis[ui].y();
    double mom = sign * inertia[ui] + (hx[ui] * uzi - hz[ui] * uxi);
    const double fxi = -sign * hz[ui] + mass[ui] * uxi;
    const double fzi = sign * hx[ui] + mass[ui] * uzi;
    a[ui + ui * kS] = sign * mom + uxi * fxi + uzi * fzi;
    for (int j = i, p = shape.parent(i); p >= 0; j = p, p = shape.parent(p)) {
      const auto uj = static_cast<std::size_t>(j), up = static_cast<std::size_t>(p);
      mom += px[uj] * fzi - pz[uj] * fxi;
      a[ui + up * kS] = tree.constants(p).revolute_sign * mom + k.axis[up].x() * fxi + k.axis[up].y() * fzi;
    }
  }
  ConstrainedAccel out;
  out.qdd.resize(n);
  Column pivot_inv;
  if (!factor_ltdl(shape, n, a.data(), kS, pivot_inv)) {
    out.qdd.setConstant(kNaN);
    out.force.fill(kNaN);
    return out;
  }
  // the rows: a point's Jacobian row and Jdot qd (as point_jacobian and
  // point_bias_acceleration), or a coordinate's unit row
  std::array<Column, kMaxTreeConstraintRows> j;
  std::array<double, kMaxTreeConstraintRows> jdot_qd{};
  const int rows = constraints.count;
  assert(rows >= 0 && rows <= kMaxTreeConstraintRows);
  for (int r = 0; r < rows; ++r) {
    const TreeConstraintRow& row = constraints.rows[static_cast<std::size_t>(r)];
    Column& jr = j[static_cast<std::size_t>(r)];
    for (int i = 0; i < n; ++i) jr[static_cast<std::size_t>(i)] = 0.0;
    if (row.point < 0) {
      assert(row.coordinate >= 0 && row.coordinate < n);
      jr[static_cast<std::size_t>(row.coordinate)] = 1.0;
      continue;
    }
    const TreePoint& pt = tree.point(row.point);
    const auto ub = static_cast<std::size_t>(pt.body);
    const Vector2d d = rotate(k.cos_angle[ub], k.sin_angle[ub], pt.position);
    const Vector2d pw = k.origin[ub] + d;
    const double w2 = k.omega[ub] * k.omega[ub], al = k.alpha_bias[ub];
    if (row.axis == 0) {
      for (int b = pt.body; b >= 0; b = shape.parent(b)) {
        const auto u = static_cast<std::size_t>(b);
        jr[u] = -tree.constants(b).revolute_sign * (pw.y() - k.origin[u].y()) + k.axis[u].x();
      }
      jdot_qd[static_cast<std::size_t>(r)] = k.accel_bias[ub].x() - al * d.y() - w2 * d.x();
    } else {
      for (int b = pt.body; b >= 0; b = shape.parent(b)) {
        const auto u = static_cast<std::size_t>(b);
        jr[u] = tree.constants(b).revolute_sign * (pw.x() - k.origin[u].x()) + k.axis[u].y();
      }
      jdot_qd[static_cast<std::size_t>(r)] = k.accel_bias[ub].y() + al * d.x() - w2 * d.y();
    }
  }
  if (velocity != nullptr) {
    // an impulse: the rows' velocities J v take the place of J a0 + Jdot qd
    for (int r = 0; r < rows; ++r) {
      const Column& jr = j[static_cast<std::size_t>(r)];
      double v = 0.0;
      for (int i = 0; i < n; ++i) v += jr[static_cast<std::size_t>(i)] * (*velocity)[i];
      jdot_qd[static_cast<std::size_t>(r)] = v;
    }
  }
  switch (rows) {
    case 0: solve_with_rows<0>(shape, n, a.data(), pivot_inv, rhs, j, jdot_qd, out); break;
    case 1: solve_with_rows<1>(shape, n, a.data(), pivot_inv, rhs, j, jdot_qd, out); break;
    case 2: solve_with_rows<2>(shape, n, a.data(), pivot_inv, rhs, j, jdot_qd, out); break;
    case 3: solve_with_rows<3>(shape, n, a.data(), pivot_inv, rhs, j, jdot_qd, out); break;
    default: solve_with_rows<4>(shape, n, a.data(), pivot_inv, rhs, j, jdot_qd, out); break;
  }
  return out;
}

}  // namespace

ConstrainedAccel constrained_dynamics(const Tree& tree, const TreeKinematics& k, const TreeVec& tau,
                                      const TreeConstraints& constraints) {
  return tree.biped_shape() ? kkt(tree, BipedShape{}, k, tau, constraints, nullptr)
                            : kkt(tree, RuntimeShape{&tree}, k, tau, constraints, nullptr);
}

ConstrainedAccel constrained_impulse(const Tree& tree, const TreeKinematics& k, const TreeVec& velocity,
                                     const TreeConstraints& constraints) {
  return tree.biped_shape() ? kkt(tree, BipedShape{}, k, velocity, constraints, &velocity)
                            : kkt(tree, RuntimeShape{&tree}, k, velocity, constraints, &velocity);
}

PinnedAccel evaluate_dynamics(const Tree& tree, const TreeVec& q, const TreeVec& qd, const TreeVec& tau,
                              int pinned_point) {
  TreeConstraints rows;
  if (pinned_point >= 0) rows.add_point(pinned_point);
  const ConstrainedAccel a = constrained_dynamics(tree, forward_kinematics(tree, q, qd), tau, rows);
  PinnedAccel out;
  out.qdd = a.qdd;
  if (pinned_point >= 0) out.force = Vector2d(a.force[0], a.force[1]);
  return out;
}

}  // namespace biped
