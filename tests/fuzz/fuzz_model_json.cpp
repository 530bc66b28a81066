// Model files: JSON text loaded through io::load_model_file, as `biped-sim --model` reads them.
// The input is written to an in-memory file (memfd) opened by its /proc/self/fd path: a disk
// file would make a run wait on the file system.
//
// Properties: only InvalidParameter is thrown, naming a field and what is wrong; a loaded
// model's parameters write to JSON and read back (as a value and as text) to the same
// parameters and model.
#include <sys/mman.h>
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "biped/io/model_json.hpp"
#include "fuzz_check.hpp"

namespace {

struct InputFile {
  int fd = -1;
  std::string path;
};

const InputFile& input_file() {
  static const InputFile file = [] {
    InputFile f;
    f.fd = memfd_create("biped-fuzz-model", 0);
    FUZZ_CHECK(f.fd >= 0, "an in-memory file for the model text");
    f.path = "/proc/self/fd/" + std::to_string(f.fd);
    return f;
  }();
  return file;
}

bool same_params(const biped::ModelParams& a, const biped::ModelParams& b) {
  return std::memcmp(&a, &b, sizeof a) == 0;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const InputFile& file = input_file();
  FUZZ_CHECK(ftruncate(file.fd, 0) == 0, "the input file empties");
  FUZZ_CHECK(pwrite(file.fd, data, size, 0) == static_cast<ssize_t>(size),
             "the input file takes the input");

  biped::ModelParams params;
  try {
    params = biped::io::load_model_file(file.path).params();
  } catch (const biped::InvalidParameter& e) {
    // "field: what is wrong", the field being "model_file" or a key of the file
    const std::string_view what = e.what();
    if (e.field().find('\0') != std::string::npos) return 0;  // what() ends at the NUL
    FUZZ_CHECK(what.substr(0, e.field().size() + 2) == e.field() + ": ",
               "an InvalidParameter starts with its field");
    FUZZ_CHECK(what.size() > e.field().size() + 2, "an InvalidParameter says what is wrong");
    return 0;
  }
  const nlohmann::json written = biped::io::model_params_to_json(params);
  const biped::ModelParams again = biped::io::model_params_from_json(written);
  FUZZ_CHECK(same_params(params, again), "model parameters read back from their JSON");
  const biped::ModelParams reparsed =
      biped::io::model_params_from_json(nlohmann::json::parse(written.dump()));
  FUZZ_CHECK(same_params(params, reparsed), "model parameters read back from their JSON text");
  const biped::Model model(reparsed);
  FUZZ_CHECK(model.total_mass() > 0.0 && model.weight() > 0.0, "a model has mass and weight");
  return 0;
}
