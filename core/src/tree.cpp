#include "biped/tree.hpp"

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
  }
  if (!(total_mass_ > 0.0)) refuse("bodies", "the total mass must be positive");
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
    const TreeBody& b = tree.body(i);
    const auto ui = static_cast<std::size_t>(i);
    // the parent's state; the world is at rest with zero angle
    double angle = 0.0, c = 1.0, s = 0.0, omega = 0.0, alpha = 0.0;
    double ox = 0.0, oz = 0.0, vx = 0.0, vz = 0.0, ax = 0.0, az = 0.0;
    if (b.parent >= 0) {
      const auto up = static_cast<std::size_t>(b.parent);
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
    double dx = c * b.joint_position.x() - s * b.joint_position.y();
    double dz = s * b.joint_position.x() + c * b.joint_position.y();
    double ux = 0.0, uz = 0.0;
    if (b.joint.type == JointType::kRevolute) {
      vx -= omega * dz;
      vz += omega * dx;
      ax += -alpha * dz - omega * omega * dx;
      az += alpha * dx - omega * omega * dz;
      angle += b.joint.sign * q[i];
      sin_cos(angle, s, c);
      omega += b.joint.sign * qd[i];
    } else {
      ux = c * b.joint.axis.x() - s * b.joint.axis.y();
      uz = s * b.joint.axis.x() + c * b.joint.axis.y();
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
    k.com[ui].x() = ox + c * b.com.x() - s * b.com.y();
    k.com[ui].y() = oz + s * b.com.x() + c * b.com.y();
  }
  return k;
}

namespace {

// the generalised force a spatial force (moment n about body j's origin, force f) puts on j's
// coordinate: S_j^T (n, f)
inline double project(const Tree& tree, const TreeKinematics& k, int j, double n, const Vector2d& f) {
  const TreeBody& b = tree.body(j);
  return b.joint.type == JointType::kRevolute ? b.joint.sign * n : k.axis[static_cast<std::size_t>(j)].dot(f);
}

}  // namespace

TreeMat mass_matrix(const Tree& tree, const TreeKinematics& k) {
  const int n = k.n;
  // composite bodies referred to each body's origin: mass, first moment sum m (c - o) and
  // rotational inertia about the origin (in scalars, as forward_kinematics)
  std::array<double, kMaxTreeDof> mass, inertia, hx, hz;  // entries [0, n) are written first
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const TreeBody& b = tree.body(i);
    const double dx = k.com[ui].x() - k.origin[ui].x(), dz = k.com[ui].y() - k.origin[ui].y();
    mass[ui] = b.mass;
    hx[ui] = b.mass * dx;
    hz[ui] = b.mass * dz;
    inertia[ui] = b.inertia + b.mass * (dx * dx + dz * dz);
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
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const TreeBody& b = tree.body(i);
    // the momentum (moment about the origin, force) of composite i moving with joint i at unit
    // rate, then moved to each ancestor's origin and projected on its joint
    double mom, fx, fz;
    if (b.joint.type == JointType::kRevolute) {
      mom = b.joint.sign * inertia[ui];
      fx = -b.joint.sign * hz[ui];
      fz = b.joint.sign * hx[ui];
    } else {
      const double ux = k.axis[ui].x(), uz = k.axis[ui].y();
      mom = hx[ui] * uz - hz[ui] * ux;
      fx = mass[ui] * ux;
      fz = mass[ui] * uz;
    }
    const auto project = [&](int j) {
      const TreeBody& bj = tree.body(j);
      const auto uj = static_cast<std::size_t>(j);
      return bj.joint.type == JointType::kRevolute ? bj.joint.sign * mom
                                                    : k.axis[uj].x() * fx + k.axis[uj].y() * fz;
    };
    m(i, i) = project(i);
    for (int j = i, p = b.parent; p >= 0; j = p, p = tree.parent(p)) {
      const auto uj = static_cast<std::size_t>(j), up = static_cast<std::size_t>(p);
      const double dx = k.origin[uj].x() - k.origin[up].x(), dz = k.origin[uj].y() - k.origin[up].y();
      mom += dx * fz - dz * fx;
      m(i, p) = m(p, i) = project(p);
    }
  }
  return m;
}

TreeVec bias_forces(const Tree& tree, const TreeKinematics& k) {
  const int n = k.n;
  const Vector2d lift(0.0, tree.gravity());  // gravity as an upward acceleration of the world
  std::array<double, kMaxTreeDof> moment;  // entries [0, n) are written first
  std::array<Vector2d, kMaxTreeDof> force;
  for (int i = 0; i < n; ++i) {
    const auto ui = static_cast<std::size_t>(i);
    const TreeBody& b = tree.body(i);
    const Vector2d d = k.com[ui] - k.origin[ui];
    const double w = k.omega[ui];
    const Vector2d a_com = k.accel_bias[ui] + k.alpha_bias[ui] * perp(d) - w * w * d;
    force[ui] = b.mass * (a_com + lift);
    moment[ui] = b.inertia * k.alpha_bias[ui] + cross(d, force[ui]);
  }
  TreeVec h(n);
  for (int i = n - 1; i >= 0; --i) {
    const auto ui = static_cast<std::size_t>(i);
    h[i] = project(tree, k, i, moment[ui], force[ui]);
    const int p = tree.parent(i);
    if (p < 0) continue;
    const auto up = static_cast<std::size_t>(p);
    moment[up] += moment[ui] + cross(k.origin[ui] - k.origin[up], force[ui]);
    force[up] += force[ui];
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
    const TreeBody& body = tree.body(b);
    j.col(b) = body.joint.type == JointType::kRevolute ? Vector2d(body.joint.sign * perp(p - k.origin[ub]))
                                                       : k.axis[ub];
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

// M = L^T D L in place, L unit lower triangular with the tree's sparsity (an entry (i, j) only
// where j is i's ancestor, so no fill-in): Featherstone's LTDL factorisation, "Rigid Body
// Dynamics Algorithms" (2008), Table 6.3. Returns false when a pivot is not positive.
bool factor_ltdl(const Tree& tree, TreeMat& h) {
  for (int k = static_cast<int>(h.rows()) - 1; k >= 0; --k) {
    if (!(h(k, k) > 0.0)) return false;
    const double pivot_inv = 1.0 / h(k, k);
    for (int i = tree.parent(k); i >= 0; i = tree.parent(i)) {
      const double a = h(k, i) * pivot_inv;
      for (int j = i; j >= 0; j = tree.parent(j)) h(i, j) -= a * h(k, j);
      h(k, i) = a;
    }
  }
  return true;
}

// x = M^-1 x from the factors
template <class Column>
void solve_ltdl(const Tree& tree, const TreeMat& h, Column&& x) {
  const int n = static_cast<int>(h.rows());
  for (int i = n - 1; i >= 0; --i) {
    for (int j = tree.parent(i); j >= 0; j = tree.parent(j)) x[j] -= h(i, j) * x[i];
  }
  for (int i = 0; i < n; ++i) x[i] /= h(i, i);
  for (int i = 0; i < n; ++i) {
    for (int j = tree.parent(i); j >= 0; j = tree.parent(j)) x[i] -= h(i, j) * x[j];
  }
}

TreeMat factored(const Tree& tree, const TreeMat& m) {
  TreeMat h = m;
  if (!factor_ltdl(tree, h)) h.setConstant(std::numeric_limits<double>::quiet_NaN());
  return h;
}

}  // namespace

TreeVec solve_free(const Tree& tree, const TreeMat& m, const TreeVec& rhs) {
  const TreeMat h = factored(tree, m);
  TreeVec x = rhs;
  solve_ltdl(tree, h, x);
  return x;
}

PinnedAccel solve_pinned(const Tree& tree, const TreeMat& m, const TreeVec& rhs, const PointJacobian& j,
                         const Vector2d& jdot_qd) {
  const TreeMat h = factored(tree, m);
  TreeVec a0 = rhs;
  solve_ltdl(tree, h, a0);
  using TreeCols2 = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::ColMajor, kMaxTreeDof, 2>;
  TreeCols2 y = j.transpose();
  solve_ltdl(tree, h, y.col(0));
  solve_ltdl(tree, h, y.col(1));
  const Eigen::Matrix2d w = j * y;  // the point's inverse apparent mass
  PinnedAccel out;
  out.force = w.inverse() * (-jdot_qd - j * a0);
  out.qdd = a0 + y * out.force;
  return out;
}

}  // namespace biped
