#include "biped/server/static_files.hpp"

#include <algorithm>
#include <system_error>

namespace biped::server {
namespace {

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

}  // namespace

StaticResult resolve_static(const std::filesystem::path& root, std::string_view target) {
  namespace fs = std::filesystem;
  StaticResult r;
  const auto query = target.find_first_of("?#");
  if (query != std::string_view::npos) target = target.substr(0, query);
  if (target.empty() || target[0] != '/') return {400, {}, "the path must start with /"};
  std::string decoded;
  for (size_t i = 0; i < target.size(); ++i) {
    if (target[i] == '%') {
      const int hi = i + 2 < target.size() ? hex_value(target[i + 1]) : -1;
      const int lo = i + 2 < target.size() ? hex_value(target[i + 2]) : -1;
      if (hi < 0 || lo < 0) return {400, {}, "bad percent escape"};
      decoded += static_cast<char>(hi * 16 + lo);
      i += 2;
    } else {
      decoded += target[i];
    }
  }
  if (decoded.find('\0') != std::string::npos) return {400, {}, "NUL in path"};
  if (decoded.find('\\') != std::string::npos) return {400, {}, "backslash in path"};
  fs::path relative;
  size_t start = 1;
  while (start <= decoded.size()) {
    size_t end = decoded.find('/', start);
    if (end == std::string::npos) end = decoded.size();
    const std::string segment = decoded.substr(start, end - start);
    if (segment == "." || segment == "..") return {400, {}, "'.' and '..' are not allowed in paths"};
    if (!segment.empty()) relative /= segment;
    start = end + 1;
  }
  if (relative.empty() || decoded.back() == '/') relative /= "index.html";
  std::error_code ec;
  const fs::path file = fs::canonical(root / relative, ec);
  if (ec) return {404, {}, "not found"};
  // the resolved file (after symlinks) must be inside the root
  const auto [root_end, file_it] = std::mismatch(root.begin(), root.end(), file.begin(), file.end());
  if (root_end != root.end()) return {403, {}, "outside the web root"};
  if (fs::is_directory(file, ec)) {
    const fs::path index = fs::canonical(file / "index.html", ec);
    if (ec) return {404, {}, "not found"};
    const auto [re, fi] = std::mismatch(root.begin(), root.end(), index.begin(), index.end());
    if (re != root.end()) return {403, {}, "outside the web root"};
    r.file = index;
  } else {
    r.file = file;
  }
  if (!fs::is_regular_file(r.file, ec)) return {404, {}, "not found"};
  return r;
}

std::string mime_type(const std::filesystem::path& file) {
  const std::string ext = file.extension().string();
  if (ext == ".html" || ext == ".htm") return "text/html; charset=utf-8";
  if (ext == ".js" || ext == ".mjs") return "text/javascript; charset=utf-8";
  if (ext == ".css") return "text/css; charset=utf-8";
  if (ext == ".json") return "application/json";
  if (ext == ".svg") return "image/svg+xml";
  if (ext == ".png") return "image/png";
  if (ext == ".ico") return "image/x-icon";
  if (ext == ".proto" || ext == ".txt" || ext == ".md") return "text/plain; charset=utf-8";
  if (ext == ".wasm") return "application/wasm";
  return "application/octet-stream";
}

}  // namespace biped::server
