#include "wire.hpp"

#include "biped/server/request_error.hpp"
#include "biped/server/wire_step.hpp"

namespace biped::server {

v1::EventType event_type(EventType t) {
  switch (t) {
    case EventType::kTouchdown:
      return v1::EVENT_TYPE_TOUCHDOWN;
    case EventType::kLiftoff:
      return v1::EVENT_TYPE_LIFTOFF;
    case EventType::kStepComplete:
      return v1::EVENT_TYPE_STEP_COMPLETE;
    case EventType::kApex:
      return v1::EVENT_TYPE_APEX;
    case EventType::kScuff:
      return v1::EVENT_TYPE_SCUFF;
    case EventType::kFall:
      return v1::EVENT_TYPE_FALL;
    case EventType::kParamChange:
      return v1::EVENT_TYPE_PARAM_CHANGE;
    case EventType::kFinished:
      return v1::EVENT_TYPE_FINISHED;
  }
  return v1::EVENT_TYPE_UNSPECIFIED;
}

void to_proto(const StepMetrics& s, v1::StepMetrics& out) { step_to_proto(s, out); }

void to_proto(const Event& e, v1::Event& out) {
  out.set_type(event_type(e.type));
  out.set_sim_time(e.t);
  out.set_leg(e.leg);
  if (e.type == EventType::kFall) out.set_reason(to_string(e.reason));
  if (e.type == EventType::kTouchdown || e.type == EventType::kLiftoff ||
      e.type == EventType::kStepComplete) {
    to_proto(e.step, *out.mutable_step());
  }
  if (e.type == EventType::kParamChange && e.key != nullptr) {
    out.set_key(e.key);
    out.set_value(e.value);
  }
}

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

}  // namespace biped::server
