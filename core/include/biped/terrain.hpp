#pragma once
// The ground as data: a height profile z = h(x), piecewise linear between vertices, flat beyond
// the first and the last. Two vertices at the same x make a vertical riser (a step up or down).
//
// Contact is on the local segment: its normal n (unit, pointing up out of the ground) and
// tangent t (unit, pointing forward, n = (-t_z, t_x)) are the frame in which friction and the
// touchdown impact are resolved. A flat run has no Terrain object at all (nullptr): the ground
// is z = 0 and every computation is the flat one, bit for bit.

#include <cstdint>
#include <memory>
#include <vector>

#include <Eigen/Core>

namespace biped {

struct RunConfig;

class Terrain {
 public:
  /// Validates the vertices (at least two, finite, x non-decreasing, no three at one x, every
  /// sloped segment within +-45 degrees); throws `InvalidParameter` (field "terrain") naming the
  /// first bad one.
  explicit Terrain(std::vector<Eigen::Vector2d> vertices);

  /// The profile `config` describes (its terrain keys), or nullptr for flat ground.
  static std::shared_ptr<const Terrain> from_config(const RunConfig& config);

  const std::vector<Eigen::Vector2d>& vertices() const noexcept { return v_; }

  /// The segment holding x: -1 left of the first vertex, i for [x_i, x_i+1), size()-1 right of
  /// the last. A riser (x_i == x_i+1) never holds an x: the segment after it does.
  int segment(double x) const noexcept;
  /// Ground height at x, m.
  double height(double x) const noexcept;
  /// Height on segment `seg`'s line at x (its extension beyond its ends), m.
  double height_on(int seg, double x) const noexcept;
  /// Unit tangent of segment `seg` (forward).
  Eigen::Vector2d tangent(int seg) const noexcept;
  /// Unit normal of segment `seg` (out of the ground).
  Eigen::Vector2d normal(int seg) const noexcept;
  /// x where segment `seg` begins (-inf for -1) and ends (+inf for the last).
  double begin_x(int seg) const noexcept;
  double end_x(int seg) const noexcept;
  /// True when x lies on a riser's line and z between its two heights (a foot striking a step's
  /// face rather than its tread), within `tol` m.
  bool on_riser(double x, double z, double tol) const noexcept;

 private:
  std::vector<Eigen::Vector2d> v_;
  // per segment (vertices i, i+1): its slope dz/dx (0 for a riser, which no x lands on)
  std::vector<double> slope_;
};

/// The deterministic generator of rough ground (splitmix64): the same seed gives the same
/// heights on every platform and compiler.
std::uint64_t splitmix64(std::uint64_t& state) noexcept;

}  // namespace biped
