#include "biped/mjcf.hpp"

#include <cstdio>
#include <vector>

namespace biped {
namespace {

// the smallest principal inertia written, kg m^2 (MuJoCo refuses zero)
constexpr double kTinyInertia = 1e-12;

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

std::string vec3(const Eigen::Vector2d& v) { return num(v.x()) + " 0 " + num(v.y()); }

class Writer {
 public:
  Writer(const Tree& tree, const MjcfOptions& options) : tree_(tree), options_(options) {
    children_.resize(static_cast<std::size_t>(tree.dof()));
    for (int i = 0; i < tree.dof(); ++i) {
      if (tree.body(i).parent >= 0) children_[static_cast<std::size_t>(tree.body(i).parent)].push_back(i);
    }
  }

  std::string document() {
    out_ += "<mujoco model=\"" + options_.model_name + "\">\n";
    out_ += "  <compiler angle=\"radian\" inertiafromgeom=\"false\"/>\n";
    out_ += "  <option gravity=\"0 0 " + num(-tree_.gravity()) + "\" jacobian=\"dense\" timestep=\"0.001\">\n";
    out_ += "    <flag contact=\"disable\"/>\n  </option>\n";
    out_ += "  <worldbody>\n";
    for (int i = 0; i < tree_.dof(); ++i) {
      if (tree_.body(i).parent < 0) body(i, {}, 2);
    }
    out_ += "  </worldbody>\n";
    if (!options_.pinned_point.empty()) {
      const TreePoint& p = tree_.point(tree_.point_index(options_.pinned_point));
      out_ += "  <equality>\n    <connect name=\"pin_" + p.name + "\" body1=\"" + tree_.body(p.body).name +
              "\" body2=\"world\" anchor=\"" + vec3(p.position) + "\"/>\n  </equality>\n";
    }
    out_ += "</mujoco>\n";
    return out_;
  }

 private:
  bool has_points(int b) const {
    for (const TreePoint& p : tree_.points()) {
      if (p.body == b) return true;
    }
    return false;
  }

  void joint(int b, const std::string& indent) {
    const TreeBody& body = tree_.body(b);
    out_ += indent + "<joint name=\"" + body.name + "\" ";
    if (body.joint.type == JointType::kRevolute) {
      out_ += "type=\"hinge\" axis=\"0 " + num(-body.joint.sign) + " 0\"";
    } else {
      out_ += "type=\"slide\" axis=\"" + vec3(body.joint.axis) + "\"";
    }
    out_ += " pos=\"0 0 0\" limited=\"false\" armature=\"0\" damping=\"0\"/>\n";
  }

  // body b, carrying the joints of the massless bodies merged into it (listed root first)
  void body(int b, std::vector<int> merged, int depth) {
    const TreeBody& tb = tree_.body(b);
    const auto& kids = children_[static_cast<std::size_t>(b)];
    merged.push_back(b);
    if (tb.mass == 0.0 && tb.inertia == 0.0) {
      const bool mergeable = kids.size() == 1 && !has_points(b) &&
                             tree_.body(kids.front()).joint_position.isZero(0.0);
      if (!mergeable) {
        throw InvalidParameter("body " + tb.name,
                               "MJCF needs mass on every moving body: a massless body must carry exactly one "
                               "child at its joint and no points");
      }
      body(kids.front(), std::move(merged), depth);
      return;
    }
    const std::string indent(static_cast<std::size_t>(2 * depth), ' ');
    const std::string inner = indent + "  ";
    out_ += indent + "<body name=\"" + tb.name + "\" pos=\"" + vec3(tree_.body(merged.front()).joint_position) +
            "\">\n";
    for (const int j : merged) joint(j, inner);
    const double iyy = tb.inertia > 0.0 ? tb.inertia : kTinyInertia;
    const double ixx = 0.5 * iyy + kTinyInertia;
    out_ += inner + "<inertial pos=\"" + vec3(tb.com) + "\" mass=\"" + num(tb.mass) + "\" diaginertia=\"" +
            num(ixx) + " " + num(iyy) + " " + num(ixx) + "\"/>\n";
    out_ += inner + "<geom type=\"sphere\" size=\"0.03\" pos=\"" + vec3(tb.com) +
            "\" contype=\"0\" conaffinity=\"0\"/>\n";
    for (const TreePoint& p : tree_.points()) {
      if (p.body == b) out_ += inner + "<site name=\"" + p.name + "\" pos=\"" + vec3(p.position) + "\"/>\n";
    }
    for (const int c : kids) body(c, {}, depth + 1);
    out_ += indent + "</body>\n";
  }

  const Tree& tree_;
  const MjcfOptions& options_;
  std::vector<std::vector<int>> children_;
  std::string out_;
};

}  // namespace

std::string to_mjcf(const Tree& tree, const MjcfOptions& options) { return Writer(tree, options).document(); }

}  // namespace biped
