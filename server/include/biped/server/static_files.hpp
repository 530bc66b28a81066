#pragma once
// Maps a request target to a file under the web root, or says why not. Nothing outside the
// canonical root is ever served: the path is percent-decoded once, any "." or ".." segment,
// backslash, NUL or bad escape is refused, and the resolved file (symlinks followed) must lie
// under the canonical root.

#include <filesystem>
#include <string>
#include <string_view>

namespace biped::server {

struct StaticResult {
  int status = 200;  // 200, 400 (bad path), 403 (outside the root), 404
  std::filesystem::path file;
  std::string reason;
};

StaticResult resolve_static(const std::filesystem::path& canonical_root, std::string_view target);
/// A Content-Type for a file name.
std::string mime_type(const std::filesystem::path& file);

}  // namespace biped::server
