#include "wire.hpp"

#include <complex>

#include "biped/mcap/channels.hpp"
#include "biped/server/request_error.hpp"

namespace biped::server {

// frames, events and steps convert as the recordings' channels do (biped/mcap/channels.hpp)
v1::EventType event_type(EventType t) { return mcap::event_type(t); }

void to_proto(const StepMetrics& s, v1::StepMetrics& out) { mcap::to_proto(s, out); }

void to_proto(const Event& e, v1::Event& out) { mcap::to_proto(e, out); }

ParamSetting setting_of(const v1::ParamValue& p, const std::string& path) {
  if (p.key().empty())
    throw RequestError("invalid_value", path + ".key: a parameter key is required", path + ".key");
  switch (p.value_case()) {
    case v1::ParamValue::kNumber:
      return {p.key(), false, "", p.number()};
    case v1::ParamValue::kText:
      return {p.key(), true, p.text(), 0.0};
    default:
      throw RequestError("invalid_value", path + ": '" + p.key() + "' needs a number or a text value",
                         p.key());
  }
}

void set_from(RunConfig& config, const Model& model, const v1::ParamValue& p, const std::string& path) {
  const ParamSetting v = setting_of(p, path);
  try {
    if (v.is_text) {
      biped::set_param(config, model, v.key, std::string_view(v.text));
    } else {
      biped::set_param(config, model, v.key, v.number);
    }
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
}

void add_terrain(const RunConfig& config, v1::RunInfo& out) {
  const std::shared_ptr<const Terrain> terrain = Terrain::from_config(config);
  if (!terrain) return;
  for (const Eigen::Vector2d& p : terrain->vertices()) {
    v1::Vec2* v = out.add_terrain();
    v->set_x(p.x());
    v->set_z(p.y());
  }
}

void add_params(const RunConfig& config, v1::RunInfo& out) {
  for (const ParamSpec& spec : param_specs()) {
    v1::ParamValue* p = out.add_params();
    p->set_key(spec.key);
    if (spec.kind == ParamKind::kChoice) {
      p->set_text(get_param_text(config, spec.key));
    } else {
      p->set_number(get_param(config, spec.key));
    }
  }
}

void add_param_summary(v1::RunInfo& out) {
  static const RunConfig defaults{};
  out.clear_controller();
  out.clear_changed_params();
  for (const v1::ParamValue& p : out.params()) {
    const ParamSpec* spec = find_param(p.key());
    if (spec == nullptr) continue;
    bool is_default = false;
    if (spec->kind == ParamKind::kChoice) {
      is_default = p.has_text() && p.text() == get_param_text(defaults, spec->key);
      if (spec->key == "controller") out.set_controller(p.text());
    } else {
      // exact: a default stays bit for bit the default unless it is changed
      is_default = p.has_number() && p.number() == get_param(defaults, spec->key);
    }
    if (!is_default) *out.add_changed_params() = p;
  }
}

namespace {

void to_proto(const std::complex<double>& m, v1::Multiplier& out) {
  out.set_re(m.real());
  out.set_im(m.imag());
  out.set_abs(std::abs(m));
}

}  // namespace

void to_proto(const Orbit& o, double value, v1::OrbitInfo& out) {
  out.set_value(value);
  out.set_converged(o.converged);
  out.set_why(o.why);
  out.set_period(static_cast<std::uint32_t>(o.period));
  out.set_iterations(static_cast<std::uint32_t>(o.iterations));
  out.set_residual(o.residual);
  for (int k = 0; k < kApexStateSize; ++k) out.add_state(o.state[k]);
  out.set_speed(o.speed);
  out.set_stride_time(o.stride_time);
  for (double e : o.eri) out.add_eri(e);
  for (const auto& m : o.multipliers) to_proto(m, *out.add_multipliers());
  out.set_max_abs_multiplier(o.max_abs_multiplier);
  out.set_stable(o.stable);
  out.set_wall_s(o.wall_seconds);
  for (double v : o.warmup_apex_speeds) out.add_warmup_apex_speeds(v);
}

void to_proto(const Bifurcation& b, v1::Bifurcation& out) {
  out.set_kind(to_string(b.kind));
  out.set_value(b.value);
  out.set_lo(b.lo);
  out.set_hi(b.hi);
  to_proto(b.inside, *out.mutable_inside());
  to_proto(b.outside, *out.mutable_outside());
}

}  // namespace biped::server
