// The planar-tree dynamics against MuJoCo, the field's standard engine: both models are written
// as MJCF from their data (biped/mjcf.hpp), loaded by MuJoCo (Debian's libmujoco-dev 2.2.2), and
// at random states the mass matrix (mj_fullM), the bias forces (mj_rne without accelerations)
// and, with a foot pinned by a `connect` equality, the constraint Jacobian MuJoCo builds
// (efc_J) and the foot's velocity-product acceleration must agree with ours to 1e-9 relative.
//
// MuJoCo's joint coordinates are relative angles and slide lengths, as the tree's are; only
// their order differs (MuJoCo numbers joints depth first), so coordinates are matched by name.
//
// The stance check compares two KKT solves of M qdd = tau - h + J^T f, J qdd + Jdot qd = 0: one
// from our M, h, J, Jdot qd and one from MuJoCo's. MuJoCo's own constrained qacc is not compared:
// its equality constraints are soft. The constraint force is the regularised solution of a
// convex problem whose reference acceleration is a spring-damper on the constraint's violation
// (solref), scaled by an impedance below 1 (solimp), so J qacc + Jdot qd is not zero: at a random
// state, where the foot is neither at the anchor MuJoCo fixed at the reference configuration nor
// at rest, the spring and damper dominate; even with the foot at its anchor and at rest, the
// default impedance leaves qacc of the order of 10 % from the rigid constraint's (13 % at one
// state measured). In flight, with no constraints, MuJoCo's forward dynamics is exact, and its
// qacc is compared with ours.

#include <gtest/gtest.h>
#include <mujoco/mujoco.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "biped/mjcf.hpp"
#include "biped/tree.hpp"
#include "biped/tree_models.hpp"
#include "random_state.hpp"

namespace biped {
namespace {

using Eigen::Vector2d;

constexpr double kTolerance = 1e-9;

template <class A, class B>
double rel_max(const A& a, const B& b) {
  return (a - b).cwiseAbs().maxCoeff() / std::max(b.cwiseAbs().maxCoeff(), 1e-300);
}

// A MuJoCo model loaded from the tree's MJCF, with its data and the map from tree
// coordinates to MuJoCo's.
class MujocoTree {
 public:
  MujocoTree(const Tree& tree, const MjcfOptions& options) : tree_(tree) {
    const std::filesystem::path path = std::filesystem::temp_directory_path() /
                                       ("biped_mjcf_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(counter_++) + ".xml");
    {
      std::ofstream out(path);
      out << to_mjcf(tree, options);
    }
    char error[1000] = "";
    model_ = mj_loadXML(path.c_str(), nullptr, error, sizeof error);
    std::filesystem::remove(path);
    if (model_ == nullptr) throw std::runtime_error(std::string("mj_loadXML: ") + error);
    data_ = mj_makeData(model_);
    for (int i = 0; i < tree.dof(); ++i) {
      const int joint = mj_name2id(model_, mjOBJ_JOINT, tree.body(i).name.c_str());
      if (joint < 0) throw std::runtime_error("no MuJoCo joint " + tree.body(i).name);
      qpos_.push_back(model_->jnt_qposadr[joint]);
      dof_.push_back(model_->jnt_dofadr[joint]);
    }
  }
  ~MujocoTree() {
    mj_deleteData(data_);
    mj_deleteModel(model_);
  }
  MujocoTree(const MujocoTree&) = delete;
  MujocoTree& operator=(const MujocoTree&) = delete;

  const mjModel* model() const { return model_; }
  mjData* data() const { return data_; }
  int nv() const { return model_->nv; }

  // sets the state and the applied generalised forces, then runs MuJoCo's forward dynamics
  void forward(const TreeVec& q, const TreeVec& qd, const TreeVec& tau) {
    for (int i = 0; i < tree_.dof(); ++i) {
      data_->qpos[qpos_[static_cast<std::size_t>(i)]] = q[i];
      data_->qvel[dof(i)] = qd[i];
      data_->qfrc_applied[dof(i)] = tau[i];
    }
    mj_forward(model_, data_);
  }

  TreeMat mass_matrix() const {
    std::vector<mjtNum> dense(static_cast<std::size_t>(nv() * nv()));
    mj_fullM(model_, dense.data(), data_->qM);
    TreeMat m(tree_.dof(), tree_.dof());
    for (int i = 0; i < tree_.dof(); ++i) {
      for (int j = 0; j < tree_.dof(); ++j) m(i, j) = dense[static_cast<std::size_t>(dof(i) * nv() + dof(j))];
    }
    return m;
  }

  TreeVec bias_forces() const {
    std::vector<mjtNum> h(static_cast<std::size_t>(nv()));
    mj_rne(model_, data_, 0, h.data());
    return from_mujoco(h.data());
  }

  TreeVec qacc() const { return from_mujoco(data_->qacc); }

  // the x and z rows of the equality constraint's Jacobian (a connect has x, y, z rows); the
  // y row, which planar joints cannot move, in `y_row`
  PointJacobian equality_jacobian(TreeRow& y_row) const {
    EXPECT_EQ(data_->nefc, 3);
    for (int r = 0; r < data_->nefc; ++r) EXPECT_EQ(data_->efc_type[r], mjCNSTR_EQUALITY);
    PointJacobian j(2, tree_.dof());
    y_row.resize(1, tree_.dof());
    for (int i = 0; i < tree_.dof(); ++i) {
      j(0, i) = data_->efc_J[0 * nv() + dof(i)];
      y_row[i] = data_->efc_J[1 * nv() + dof(i)];
      j(1, i) = data_->efc_J[2 * nv() + dof(i)];
    }
    return j;
  }

  // the site's acceleration with qacc = 0 (Jdot qd), from MuJoCo's own recursion
  Vector2d site_bias_acceleration(const std::string& site) const {
    const int id = mj_name2id(model_, mjOBJ_SITE, site.c_str());
    EXPECT_GE(id, 0);
    std::vector<mjtNum> saved(data_->qacc, data_->qacc + nv());
    for (int i = 0; i < nv(); ++i) data_->qacc[i] = 0.0;
    mj_rnePostConstraint(model_, data_);
    mjtNum acc[6];
    mj_objectAcceleration(model_, data_, mjOBJ_SITE, id, acc, 0);
    for (int i = 0; i < nv(); ++i) data_->qacc[i] = saved[static_cast<std::size_t>(i)];
    // MuJoCo's recursion starts from the world accelerating against gravity
    return {acc[3] + model_->opt.gravity[0], acc[5] + model_->opt.gravity[2]};
  }

 private:
  int dof(int i) const { return dof_[static_cast<std::size_t>(i)]; }
  TreeVec from_mujoco(const mjtNum* v) const {
    TreeVec out(tree_.dof());
    for (int i = 0; i < tree_.dof(); ++i) out[i] = v[dof(i)];
    return out;
  }

  static inline int counter_ = 0;
  const Tree& tree_;
  mjModel* model_ = nullptr;
  mjData* data_ = nullptr;
  std::vector<int> qpos_, dof_;
};

struct Case {
  const char* name;
  Tree tree;
};

std::vector<Case> cases() {
  const Model model;
  return {{"telescoping", telescoping_tree(model)}, {"articulated", articulated_tree(model)}};
}

// random states of either model: the hip near 1 m, a leg length or knee flexion in range
void random_tree_state(std::mt19937_64& rng, TreeVec& q, TreeVec& qd, TreeVec& tau) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  q.resize(7);
  qd.resize(7);
  tau.resize(7);
  q << 3.0 * u(rng), 1.0 + 0.2 * u(rng), 0.5 * u(rng), 0.8 * u(rng), 0.8 * u(rng), 0.8 + 0.2 * u(rng),
      0.7 + 0.3 * u(rng);
  for (int i = 0; i < 7; ++i) {
    qd[i] = 2.0 * u(rng);
    tau[i] = i < 3 ? 0.0 : 100.0 * u(rng);
  }
}

TEST(Mujoco, MassMatrixAndBiasForcesAgreeInFlight) {
  for (const Case& c : cases()) {
    SCOPED_TRACE(c.name);
    MujocoTree mj(c.tree, {});
    ASSERT_EQ(mj.nv(), 7);
    std::mt19937_64 rng(31);
    double worst_m = 0.0, worst_h = 0.0, worst_a = 0.0;
    for (int trial = 0; trial < 200; ++trial) {
      TreeVec q, qd, tau;
      random_tree_state(rng, q, qd, tau);
      mj.forward(q, qd, tau);
      const TreeKinematics k = forward_kinematics(c.tree, q, qd);
      const TreeMat m = mass_matrix(c.tree, k);
      const TreeVec h = bias_forces(c.tree, k);
      worst_m = std::max(worst_m, rel_max(m, mj.mass_matrix()));
      worst_h = std::max(worst_h, rel_max(h, mj.bias_forces()));
      worst_a = std::max(worst_a, rel_max(solve_free(c.tree, m, tau - h), mj.qacc()));
    }
    EXPECT_LT(worst_m, kTolerance);
    EXPECT_LT(worst_h, kTolerance);
    EXPECT_LT(worst_a, kTolerance);
    std::printf("%s in flight: M within %.2g, h within %.2g, qdd within %.2g of MuJoCo (relative)\n", c.name,
                worst_m, worst_h, worst_a);
  }
}

TEST(Mujoco, PinnedFootAgreesWithTheEqualityConstraint) {
  for (const Case& c : cases()) {
    SCOPED_TRACE(c.name);
    for (const char* foot : {"foot_0", "foot_1"}) {
      SCOPED_TRACE(foot);
      MujocoTree mj(c.tree, {"biped", foot});
      const int point = c.tree.point_index(foot);
      std::mt19937_64 rng(32);
      double worst_j = 0.0, worst_b = 0.0, worst_a = 0.0, worst_f = 0.0;
      for (int trial = 0; trial < 100; ++trial) {
        TreeVec q, qd, tau;
        random_tree_state(rng, q, qd, tau);
        mj.forward(q, qd, tau);
        const TreeKinematics k = forward_kinematics(c.tree, q, qd);
        TreeRow y_row;
        const PointJacobian j_mj = mj.equality_jacobian(y_row);
        const PointJacobian j = point_jacobian(c.tree, k, point);
        EXPECT_LT(y_row.cwiseAbs().maxCoeff(), 1e-14);
        worst_j = std::max(worst_j, rel_max(j, j_mj));
        const Vector2d b = point_bias_acceleration(c.tree, k, point);
        const Vector2d b_mj = mj.site_bias_acceleration(foot);
        worst_b = std::max(worst_b, (b - b_mj).norm() / std::max(b_mj.norm(), 1.0));
        const PinnedAccel ours = solve_pinned(c.tree, mass_matrix(c.tree, k), tau - bias_forces(c.tree, k), j, b);
        const PinnedAccel theirs = solve_pinned(c.tree, mj.mass_matrix(), tau - mj.bias_forces(), j_mj, b_mj);
        worst_a = std::max(worst_a, rel_max(ours.qdd, theirs.qdd));
        worst_f = std::max(worst_f, (ours.force - theirs.force).norm() / theirs.force.norm());
      }
      EXPECT_LT(worst_j, kTolerance);
      EXPECT_LT(worst_b, kTolerance);
      EXPECT_LT(worst_a, kTolerance);
      EXPECT_LT(worst_f, kTolerance);
      std::printf("%s, %s pinned: J within %.2g, Jdot qd %.2g, qdd %.2g, foot force %.2g of MuJoCo (relative)\n",
                  c.name, foot, worst_j, worst_b, worst_a, worst_f);
    }
  }
}

TEST(Mujoco, MjcfIsPlanarWithoutContactsOrDamping) {
  const std::string xml = to_mjcf(articulated_tree(Model()), {"biped", "foot_0"});
  EXPECT_NE(xml.find("contype=\"0\" conaffinity=\"0\""), std::string::npos);
  EXPECT_NE(xml.find("armature=\"0\" damping=\"0\""), std::string::npos);
  EXPECT_NE(xml.find("<connect name=\"pin_foot_0\" body1=\"shank_0\""), std::string::npos);
  MujocoTree mj(articulated_tree(Model()), {});
  EXPECT_EQ(mj.model()->nbody, 6);  // the world, the torso with the base's three joints, 4 segments
  EXPECT_EQ(mj.model()->nv, 7);
  EXPECT_NEAR(mj.model()->opt.gravity[2], -9.81, 0.0);
  double mass = 0.0;
  for (int b = 0; b < mj.model()->nbody; ++b) mass += mj.model()->body_mass[b];
  EXPECT_NEAR(mass, Model().total_mass(), 1e-12);
}

}  // namespace
}  // namespace biped
