#include "biped/terrain.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "biped/model.hpp"
#include "biped/params.hpp"

namespace biped {

std::uint64_t splitmix64(std::uint64_t& state) noexcept {
  std::uint64_t z = (state += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

Terrain::Terrain(std::vector<Eigen::Vector2d> vertices) : v_(std::move(vertices)) {
  auto fail = [](size_t i, const std::string& what) {
    std::ostringstream msg;
    msg << "vertex " << i << ": " << what;
    throw InvalidParameter("terrain", msg.str());
  };
  if (v_.size() < 2) throw InvalidParameter("terrain", "a profile needs at least two vertices");
  for (size_t i = 0; i < v_.size(); ++i) {
    if (!v_[i].allFinite()) fail(i, "coordinates must be finite numbers");
    if (std::abs(v_[i].y()) > 1000.0) fail(i, "height must be within +-1000 m");
    if (i == 0) continue;
    const double dx = v_[i].x() - v_[i - 1].x();
    if (dx < 0.0) fail(i, "x must not decrease along the profile");
    if (dx == 0.0 && i >= 2 && v_[i - 1].x() == v_[i - 2].x()) {
      fail(i, "at most two vertices may share an x (one riser)");
    }
    if (dx > 0.0 && std::abs(v_[i].y() - v_[i - 1].y()) > dx) {
      fail(i, "a sloped segment must be within +-45 degrees (|dz| <= dx)");
    }
  }
  if (v_.front().x() == v_[1].x() || v_.back().x() == v_[v_.size() - 2].x()) {
    throw InvalidParameter("terrain", "a profile may not begin or end with a riser");
  }
  slope_.resize(v_.size() - 1);
  for (size_t i = 0; i + 1 < v_.size(); ++i) {
    const double dx = v_[i + 1].x() - v_[i].x();
    slope_[i] = dx > 0.0 ? (v_[i + 1].y() - v_[i].y()) / dx : 0.0;
  }
}

std::shared_ptr<const Terrain> Terrain::from_config(const RunConfig& c) {
  const TerrainParams& p = c.terrain;
  std::vector<Eigen::Vector2d> v;
  switch (p.kind) {
    case TerrainKind::kFlat: return nullptr;
    case TerrainKind::kGrade:
      v = {{p.start, 0.0}, {p.start + p.length, p.grade * p.length}};
      break;
    case TerrainKind::kStep:
      // a tread of 1 m on either side keeps the profile from beginning or ending on the riser
      v = {{p.start - 1.0, 0.0}, {p.start, 0.0}, {p.start, p.step}, {p.start + 1.0, p.step}};
      break;
    case TerrainKind::kProfile:
      if (!p.points) throw InvalidParameter("terrain", "a profile needs its vertices");
      for (const auto& xz : *p.points) v.emplace_back(xz[0], xz[1]);
      break;
    case TerrainKind::kRough: {
      // heights uniform in [-roughness, roughness] at every spacing, zero at both ends so the
      // rough stretch joins the flat ground
      std::uint64_t state = static_cast<std::uint64_t>(p.seed);
      const int n = std::max(1, static_cast<int>(std::floor(p.length / p.spacing + 1e-9)));
      v.reserve(static_cast<size_t>(n) + 1);
      for (int i = 0; i <= n; ++i) {
        const double u = static_cast<double>(splitmix64(state) >> 11) * 0x1.0p-53;  // [0, 1)
        const double z = (i == 0 || i == n) ? 0.0 : p.roughness * (2.0 * u - 1.0);
        v.emplace_back(p.start + static_cast<double>(i) * p.spacing, z);
      }
      break;
    }
  }
  return std::make_shared<const Terrain>(std::move(v));
}

int Terrain::segment(double x) const noexcept {
  // the last vertex with x_i <= x; after a riser's pair, the second one (upper_bound)
  const auto it = std::upper_bound(v_.begin(), v_.end(), x,
                                   [](double value, const Eigen::Vector2d& p) { return value < p.x(); });
  return static_cast<int>(it - v_.begin()) - 1;
}

double Terrain::height_on(int seg, double x) const noexcept {
  if (seg < 0) return v_.front().y();
  if (seg >= static_cast<int>(slope_.size())) return v_.back().y();
  const Eigen::Vector2d& a = v_[static_cast<size_t>(seg)];
  return a.y() + slope_[static_cast<size_t>(seg)] * (x - a.x());
}

double Terrain::height(double x) const noexcept { return height_on(segment(x), x); }

Eigen::Vector2d Terrain::tangent(int seg) const noexcept {
  if (seg < 0 || seg >= static_cast<int>(slope_.size())) return {1.0, 0.0};
  const double k = slope_[static_cast<size_t>(seg)];
  const double inv = 1.0 / std::sqrt(1.0 + k * k);
  return {inv, k * inv};
}

Eigen::Vector2d Terrain::normal(int seg) const noexcept {
  const Eigen::Vector2d t = tangent(seg);
  return {-t.y(), t.x()};
}

double Terrain::begin_x(int seg) const noexcept {
  if (seg < 0) return -std::numeric_limits<double>::infinity();
  return v_[static_cast<size_t>(seg)].x();
}

double Terrain::end_x(int seg) const noexcept {
  if (seg + 1 >= static_cast<int>(v_.size())) return std::numeric_limits<double>::infinity();
  return v_[static_cast<size_t>(seg) + 1].x();
}

bool Terrain::on_riser(double x, double z, double tol) const noexcept {
  for (size_t i = 0; i + 1 < v_.size(); ++i) {
    if (v_[i].x() != v_[i + 1].x()) continue;
    const double lo = std::min(v_[i].y(), v_[i + 1].y()), hi = std::max(v_[i].y(), v_[i + 1].y());
    if (std::abs(x - v_[i].x()) <= tol && z < hi - tol && z > lo - tol) return true;
  }
  return false;
}

}  // namespace biped
