// The hand-written proto message biped.v1.StepMetrics against the core's one list of step
// metrics: a field added to one and not the other fails here.

#include <gtest/gtest.h>

#include <set>
#include <string>
#include <type_traits>

#include "biped/server/wire_step.hpp"
#include "biped/step_metrics.hpp"

namespace biped::server {
namespace {

using google::protobuf::Descriptor;
using google::protobuf::FieldDescriptor;

FieldDescriptor::Type proto_type(StepMetricType t) {
  switch (t) {
    case StepMetricType::kInt: return FieldDescriptor::TYPE_INT32;
    case StepMetricType::kDouble: return FieldDescriptor::TYPE_DOUBLE;
    case StepMetricType::kBool: return FieldDescriptor::TYPE_BOOL;
  }
  return FieldDescriptor::TYPE_GROUP;
}

TEST(WireStep, ProtoStepMetricsHasExactlyTheListsFieldsWithTheirTypes) {
  const Descriptor* message = v1::StepMetrics::descriptor();
  std::set<std::string> listed;
  for (const StepMetricField& f : step_metric_fields()) {
    listed.insert(f.proto_name);
    const FieldDescriptor* field = message->FindFieldByName(f.proto_name);
    ASSERT_NE(field, nullptr) << "biped.v1.StepMetrics has no field " << f.proto_name;
    EXPECT_EQ(field->type(), proto_type(f.type)) << f.proto_name;
    EXPECT_FALSE(field->is_repeated()) << f.proto_name;
  }
  for (int i = 0; i < message->field_count(); ++i) {
    EXPECT_TRUE(listed.count(message->field(i)->name()))
        << "biped.v1.StepMetrics." << message->field(i)->name() << " is not in BIPED_STEP_METRICS";
  }
  EXPECT_EQ(static_cast<size_t>(message->field_count()), step_metric_fields().size());
}

TEST(WireStep, EveryMetricReachesItsProtoField) {
  StepMetrics s;
  int k = 0;
  const auto fill = [&k](auto& v) {
    ++k;
    using T = std::remove_reference_t<decltype(v)>;
    if constexpr (std::is_same_v<T, bool>) {
      v = !v;
    } else if constexpr (std::is_same_v<T, int>) {
      v = 100 + k;
    } else {
      v = 0.5 + 0.25 * k;
    }
  };
#define FILL(type, name, proto_name, initial, unit, description) fill(s.name);
  BIPED_STEP_METRICS(FILL)
#undef FILL
  v1::StepMetrics out;
  step_to_proto(s, out);
#define SAME(type, name, proto_name, initial, unit, description) \
  EXPECT_EQ(out.proto_name(), s.name) << #proto_name;
  BIPED_STEP_METRICS(SAME)
#undef SAME
  EXPECT_EQ(out.stance_force(), s.R);
  EXPECT_EQ(out.eta_measured(), s.eta_measured);
}

TEST(WireStep, HelloListsTheMetricsWithJsonNamesAndUnits) {
  v1::HelloReply hello;
  describe_step_metrics(hello);
  ASSERT_EQ(static_cast<size_t>(hello.step_metrics_size()), step_metric_fields().size());
  for (int i = 0; i < hello.step_metrics_size(); ++i) {
    const v1::StepMetricField& m = hello.step_metrics(i);
    const StepMetricField& f = step_metric_fields()[static_cast<size_t>(i)];
    EXPECT_EQ(m.name(), f.proto_name);
    EXPECT_EQ(m.unit(), f.unit);
    EXPECT_EQ(m.description(), f.description);
    const auto* field = v1::StepMetrics::descriptor()->FindFieldByName(f.proto_name);
    ASSERT_NE(field, nullptr) << f.proto_name;
    EXPECT_EQ(m.json_name(), field->json_name());
  }
  const auto find = [&](const std::string& name) {
    for (const v1::StepMetricField& m : hello.step_metrics()) {
      if (m.name() == name) return m;
    }
    return v1::StepMetricField();
  };
  EXPECT_EQ(find("stance_force").json_name(), "stanceForce");
  EXPECT_EQ(find("stance_force").unit(), "N");
  EXPECT_EQ(find("eta_measured").json_name(), "etaMeasured");
  EXPECT_EQ(find("vx_i").json_name(), "vxI");
  EXPECT_EQ(find("vx_i").unit(), "m/s");
  EXPECT_EQ(find("impulse_x").unit(), "N s");
}

}  // namespace
}  // namespace biped::server
