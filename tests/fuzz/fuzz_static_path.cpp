// HTTP request targets resolved to files under the web root (resolve_static), against a small
// web root made at start-up next to a "secret" folder it must never reach, with symlinks that
// stay inside the root, lead out of it, and loop.
//
// Properties: the status is one of 200, 400, 403, 404; a refusal gives a reason and no file;
// a resolved file is a regular file of the web root (its canonical path lies inside the
// canonical root, and it is one of the files put there), never the secret.
#include <unistd.h>

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <string_view>
#include <system_error>

#include "biped/server/static_files.hpp"
#include "fuzz_check.hpp"

namespace {

namespace fs = std::filesystem;

struct WebRoot {
  fs::path base;    // holds root/ and secret/
  fs::path root;    // canonical
  fs::path secret;  // canonical, outside the root
  std::set<fs::path> files;
};

void write_file(const fs::path& p, std::string_view text) {
  std::ofstream out(p);
  out << text;
}

WebRoot make_web_root() {
  const char* tmp = std::getenv("TMPDIR");
  std::string dir = std::string(tmp != nullptr && *tmp != '\0' ? tmp : "/tmp") +
                    "/biped-fuzz-web-XXXXXX";
  FUZZ_CHECK(mkdtemp(dir.data()) != nullptr, "a scratch folder for the web root");
  WebRoot w;
  w.base = fs::canonical(dir);
  const fs::path root = w.base / "root";
  fs::create_directories(root / "js" / "lib");
  fs::create_directories(root / "empty");
  fs::create_directories(w.base / "secret");
  write_file(w.base / "secret" / "passwd", "root:x:0:0\n");
  write_file(w.base / "secret" / "index.html", "secret\n");
  write_file(w.base / "root.txt", "beside the root\n");
  for (const char* f : {"index.html", "app.js", "style.css", "js/main.js", "js/lib/index.html",
                        "with space.txt", "%41.txt"}) {
    write_file(root / f, "served\n");
  }
  // inside the root: allowed; out of it: refused (403); loops and dangling links: 404
  fs::create_directory_symlink("js", root / "scripts");
  fs::create_symlink("app.js", root / "alias.js");
  fs::create_directory_symlink("../secret", root / "out");
  fs::create_symlink("../secret/passwd", root / "passwd");
  fs::create_symlink("/etc/passwd", root / "etc");
  fs::create_symlink("loop", root / "loop");
  fs::create_symlink("missing", root / "dangling");
  fs::create_symlink("../secret/index.html", root / "empty" / "index.html");
  w.root = fs::canonical(root);
  w.secret = fs::canonical(w.base / "secret");
  for (const auto& entry : fs::recursive_directory_iterator(w.root)) {
    if (!entry.is_symlink() && entry.is_regular_file()) w.files.insert(entry.path());
  }
  return w;
}

const WebRoot& web_root() {
  static const WebRoot w = make_web_root();
  return w;
}

void remove_web_root() {
  std::error_code ec;
  fs::remove_all(web_root().base, ec);
}

bool inside(const fs::path& root, const fs::path& p) {
  const auto [r, q] = std::mismatch(root.begin(), root.end(), p.begin(), p.end());
  return r == root.end() && q != p.end();
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  (void)web_root();
  std::atexit(remove_web_root);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const WebRoot& w = web_root();
  const std::string_view target(reinterpret_cast<const char*>(data), size);
  const biped::server::StaticResult r = biped::server::resolve_static(w.root, target);
  FUZZ_CHECK(r.status == 200 || r.status == 400 || r.status == 403 || r.status == 404,
             "the status is 200, 400, 403 or 404");
  if (r.status != 200) {
    FUZZ_CHECK(!r.reason.empty(), "a refusal gives its reason");
    FUZZ_CHECK(r.file.empty(), "a refusal names no file");
    return 0;
  }
  std::error_code ec;
  const fs::path canonical = fs::canonical(r.file, ec);
  if (ec || !inside(w.root, canonical) || inside(w.secret, canonical) ||
      w.files.count(canonical) == 0) {
    std::fprintf(stderr, "target '%.*s' resolved to '%s' (canonical '%s'), root '%s'\n",
                 static_cast<int>(size), target.data(), r.file.c_str(), canonical.c_str(),
                 w.root.c_str());
  }
  FUZZ_CHECK(!ec, "a resolved file exists");
  FUZZ_CHECK(inside(w.root, r.file) && inside(w.root, canonical),
             "a resolved file lies inside the web root");
  FUZZ_CHECK(!inside(w.secret, canonical), "the secret is never served");
  FUZZ_CHECK(w.files.count(canonical) == 1, "a resolved file is one of the web root's files");
  FUZZ_CHECK(fs::is_regular_file(canonical), "a resolved file is a regular file");
  FUZZ_CHECK(!biped::server::mime_type(r.file).empty(), "a resolved file has a content type");
  return 0;
}
