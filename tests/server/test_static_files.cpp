// Static file resolution: only files under the canonical web root, whatever the spelling.

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "biped/server/static_files.hpp"

namespace biped::server {
namespace {

namespace fs = std::filesystem;

class StaticFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    base_ = fs::temp_directory_path() / ("biped-static-" + std::to_string(::getpid()));
    fs::remove_all(base_);
    fs::create_directories(base_ / "web" / "js");
    fs::create_directories(base_ / "secret");
    std::ofstream(base_ / "web" / "index.html") << "<html>";
    std::ofstream(base_ / "web" / "js" / "app.js") << "1";
    std::ofstream(base_ / "secret" / "key.txt") << "secret";
    fs::create_symlink(base_ / "secret" / "key.txt", base_ / "web" / "leak.txt");
    fs::create_directory_symlink(base_ / "secret", base_ / "web" / "leakdir");
    root_ = fs::canonical(base_ / "web");
  }
  void TearDown() override { fs::remove_all(base_); }
  fs::path base_, root_;
};

TEST_F(StaticFiles, ServesFilesUnderTheRoot) {
  EXPECT_EQ(resolve_static(root_, "/").file, root_ / "index.html");
  EXPECT_EQ(resolve_static(root_, "/index.html?v=2").file, root_ / "index.html");
  EXPECT_EQ(resolve_static(root_, "/js/app.js").file, root_ / "js" / "app.js");
  EXPECT_EQ(resolve_static(root_, "/js/app%2Ejs").file, root_ / "js" / "app.js");
  EXPECT_EQ(resolve_static(root_, "/missing.html").status, 404);
}

TEST_F(StaticFiles, RefusesEveryTraversalSpelling) {
  for (const char* target :
       {"/../secret/key.txt", "/js/../../secret/key.txt", "/%2e%2e/secret/key.txt", "/%2E%2E%2Fsecret%2Fkey.txt",
        "/..%2fsecret%2fkey.txt", "/.%2e/secret/key.txt", "/js/%2e%2e/%2e%2e/secret/key.txt", "/./index.html",
        "/..\\secret\\key.txt", "/%5c..%5csecret", "/index.html%00.js", "/%zz", "/%2", "relative"}) {
    const StaticResult r = resolve_static(root_, target);
    EXPECT_EQ(r.status, 400) << target;
    EXPECT_TRUE(r.file.empty()) << target;
  }
}

TEST_F(StaticFiles, RefusesSymlinksOutOfTheRoot) {
  EXPECT_EQ(resolve_static(root_, "/leak.txt").status, 403);
  EXPECT_EQ(resolve_static(root_, "/leakdir/key.txt").status, 403);
}

}  // namespace
}  // namespace biped::server
