#pragma once
// A planar tree written as MuJoCo's MJCF, so that a second engine can load the same model
// (tests/core/test_mujoco.cpp cross-checks the dynamics against MuJoCo).
//
// The plane is MuJoCo's x-z plane: slides along x and z, hinges about y. Our angles are
// counter-clockwise seen with x forward and z up, which is a turn about -y, so a revolute joint
// of sign +1 is a hinge about (0, -1, 0). Each body's inertia is explicit: its planar inertia
// about y, and half of it plus a tiny value about x and z (MuJoCo's compiler wants positive
// principal inertias obeying the triangle inequality; rotations about x and z are no degrees of
// freedom here, so those values cannot affect the motion). A point mass (zero planar inertia)
// gets 1e-12 kg m^2 about y for the same reason, far below any tolerance the comparison uses.
// No contacts (contype and conaffinity 0), no armature, no damping, no limits. A massless body
// whose only child sits at its joint (the floating base's x and z slides) is merged into that
// child as one MuJoCo body with several joints, which MuJoCo applies in order, as the tree does.

#include <string>

#include "biped/tree.hpp"

namespace biped {

struct MjcfOptions {
  /// The `<mujoco model="...">` name.
  std::string model_name = "biped";
  /// A point of the tree to pin to the world with a `connect` equality (the stance foot);
  /// empty: none.
  std::string pinned_point;
};

/// The tree as an MJCF document. Joints and bodies carry the tree's body names, sites the
/// tree's point names. Throws `InvalidParameter` for a tree MJCF cannot express (a massless
/// body that cannot be merged) or an unknown pinned point.
std::string to_mjcf(const Tree& tree, const MjcfOptions& options = {});

}  // namespace biped
