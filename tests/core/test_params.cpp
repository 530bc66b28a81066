// Bad input to the parameter registry and to model files: each refused naming the field.

#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>

#include "biped/io/model_json.hpp"
#include "biped/params.hpp"

namespace biped {
namespace {

std::string error_field(RunConfig& c, const std::string& key, const std::string& text) {
  const Model model;
  const RunConfig before = c;
  try {
    set_param(c, model, key, text);
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(c.control.stance_force, before.control.stance_force);  // unchanged
    EXPECT_EQ(c.dt, before.dt);
    return e.field() + " | " + e.what();
  }
  return "";
}

TEST(Params, EveryKeyHasUnitRangeAndDefault) {
  for (const ParamSpec& s : param_specs()) {
    EXPECT_FALSE(s.key.empty());
    EXPECT_FALSE(s.description.empty()) << s.key;
    EXPECT_FALSE(s.default_text.empty()) << s.key;
    if (s.kind == ParamKind::kNumber) {
      EXPECT_LT(s.min, s.max) << s.key;
    }
  }
  for (const char* key : {"stance_force", "leg_extension", "initial_speed", "eta", "integrator",
                          "dt", "controller", "target_speed"}) {
    EXPECT_NE(find_param(key), nullptr) << key;
  }
  const RunConfig defaults;
  validate(defaults, Model());
}

TEST(Params, GoodValuesAreSet) {
  RunConfig c;
  const Model m;
  set_param(c, m, "stance_force", "1500");
  set_param(c, m, "controller", "regulated");
  set_param(c, m, "integrator", "dopri5");
  EXPECT_EQ(c.control.stance_force, 1500.0);
  EXPECT_EQ(c.control.mode, ControllerMode::kRegulated);
  EXPECT_EQ(c.integrator, IntegratorKind::kDopri5);
  EXPECT_EQ(get_param_text(c, "controller"), "regulated");
}

TEST(Params, UnknownKeyIsNamedWithTheKnownOnes) {
  RunConfig c;
  const std::string e = error_field(c, "stance_forse", "1400");
  EXPECT_NE(e.find("stance_forse"), std::string::npos);
  EXPECT_NE(e.find("stance_force"), std::string::npos);  // lists the known keys
}

TEST(Params, TextThatIsNotANumber) {
  RunConfig c;
  EXPECT_NE(error_field(c, "stance_force", "abc").find("not a number"), std::string::npos);
  EXPECT_NE(error_field(c, "stance_force", "").find("stance_force"), std::string::npos);
  EXPECT_NE(error_field(c, "stance_force", "1400N").find("not a number"), std::string::npos);
  EXPECT_NE(error_field(c, "dt", "1e999").find("dt"), std::string::npos);
}

TEST(Params, NanAndInfinityAreRefused) {
  RunConfig c;
  for (const char* text : {"nan", "NaN", "inf", "-inf", "infinity"}) {
    EXPECT_NE(error_field(c, "stance_force", text).find("finite"), std::string::npos) << text;
    EXPECT_NE(error_field(c, "leg_extension", text).find("leg_extension"), std::string::npos);
  }
}

TEST(Params, OutOfRangeNamesTheRange) {
  RunConfig c;
  const std::string r = error_field(c, "stance_force", "700");
  EXPECT_NE(r.find("m g"), std::string::npos) << r;
  const std::string d = error_field(c, "duration", "-1");
  EXPECT_NE(d.find("[0, 1000000]"), std::string::npos) << d;
  EXPECT_NE(error_field(c, "dt", "0").find("dt"), std::string::npos);
  EXPECT_NE(error_field(c, "eta", "0").find("(0, 2]"), std::string::npos);
  EXPECT_NE(error_field(c, "target_speed", "-3").find("target_speed"), std::string::npos);
}

TEST(Params, ChoiceKeysListTheirChoices) {
  RunConfig c;
  const std::string e = error_field(c, "controller", "fast");
  EXPECT_NE(e.find("paper, regulated"), std::string::npos) << e;
  EXPECT_NE(error_field(c, "integrator", "euler").find("rk4, dopri5"), std::string::npos);
  const Model m;
  EXPECT_THROW(set_param(c, m, "controller", 0.5), InvalidParameter);
  EXPECT_THROW(set_param(c, m, "controller", 2.0), InvalidParameter);
}

TEST(Params, CrossFieldRules) {
  RunConfig c;
  EXPECT_NE(error_field(c, "retract_length", "0.9").find("touchdown_length"), std::string::npos);
}

std::string write_temp(const std::string& text) {
  char name[] = "/tmp/biped-model-XXXXXX";
  const int fd = mkstemp(name);
  EXPECT_GE(fd, 0);
  std::FILE* f = fdopen(fd, "w");
  std::fputs(text.c_str(), f);
  std::fclose(f);
  return name;
}

std::string model_error(const std::string& text) {
  const std::string path = write_temp(text);
  try {
    io::load_model_file(path);
  } catch (const InvalidParameter& e) {
    std::remove(path.c_str());
    return e.field();
  }
  std::remove(path.c_str());
  return "";
}

TEST(ModelFile, GoodFileLoads) {
  const std::string path = write_temp(R"({"torso_mass": 50.0, "foot_mass": 0.5})");
  const Model m = io::load_model_file(path);
  std::remove(path.c_str());
  EXPECT_EQ(m.params().torso_mass, 50.0);
  EXPECT_NEAR(m.total_mass(), 50.0 + 2 * 11.5 + 2 * 0.5, 1e-12);
}

TEST(ModelFile, BadFilesAreRefusedNamingTheField) {
  EXPECT_EQ(model_error(R"({"torso_mas": 50})"), "torso_mas");
  EXPECT_EQ(model_error(R"({"torso_mass": "heavy"})"), "torso_mass");
  EXPECT_EQ(model_error(R"({"torso_mass": -1})"), "torso_mass");
  EXPECT_EQ(model_error(R"({"leg_inertia": 0})"), "leg_inertia");
  EXPECT_EQ(model_error(R"({"gravity": 1e400})"), "model_file");  // not valid JSON number range
  EXPECT_EQ(model_error(R"([1, 2])"), "model_file");
  EXPECT_EQ(model_error(R"({"torso_mass": 50,)"), "model_file");
  EXPECT_EQ(model_error(""), "model_file");
  EXPECT_EQ(model_error(R"({"min_leg_length": 0.9})"), "nominal_leg_length");
  EXPECT_THROW(io::load_model_file("/nonexistent/model.json"), InvalidParameter);
}

}  // namespace
}  // namespace biped
