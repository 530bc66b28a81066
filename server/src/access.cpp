#include "biped/server/access.hpp"

#include <algorithm>
#include <cctype>
#include <stdexcept>

namespace biped::server {
namespace {

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& ch : out) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  return out;
}

bool iequals(std::string_view a, std::string_view b) {
  return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](char x, char y) {
           return std::tolower(static_cast<unsigned char>(x)) == std::tolower(static_cast<unsigned char>(y));
         });
}

int hex_value(char ch) {
  if (ch >= '0' && ch <= '9') return ch - '0';
  if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
  if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
  return -1;
}

std::string percent_decode(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '%' && i + 2 < s.size()) {
      const int hi = hex_value(s[i + 1]);
      const int lo = hex_value(s[i + 2]);
      if (hi >= 0 && lo >= 0) {
        out += static_cast<char>(hi * 16 + lo);
        i += 2;
        continue;
      }
    }
    out += s[i] == '+' ? ' ' : s[i];
  }
  return out;
}

// "scheme://host[:port]" -> "host[:port]" in lower case, default ports dropped; "" if malformed.
std::string origin_authority(std::string_view origin, std::string* scheme_out = nullptr) {
  const auto sep = origin.find("://");
  if (sep == std::string_view::npos || sep == 0) return "";
  const std::string scheme = lower(origin.substr(0, sep));
  std::string authority = lower(origin.substr(sep + 3));
  if (authority.empty() || authority.find_first_of("/?#@ ") != std::string::npos) return "";
  if (scheme_out != nullptr) *scheme_out = scheme;
  if ((scheme == "http" || scheme == "ws") && authority.size() > 3 &&
      authority.compare(authority.size() - 3, 3, ":80") == 0) {
    authority.resize(authority.size() - 3);
  } else if ((scheme == "https" || scheme == "wss") && authority.size() > 4 &&
             authority.compare(authority.size() - 4, 4, ":443") == 0) {
    authority.resize(authority.size() - 4);
  }
  return authority;
}

std::string host_authority(std::string_view host) {
  std::string h = lower(trim(host));
  if (h.size() > 3 && h.compare(h.size() - 3, 3, ":80") == 0) h.resize(h.size() - 3);
  if (h.size() > 4 && h.compare(h.size() - 4, 4, ":443") == 0) h.resize(h.size() - 4);
  return h;
}

// "HTTPS://Example.org:443" -> "https://example.org"; "" if malformed.
std::string normalized_origin(std::string_view origin) {
  std::string scheme;
  const std::string authority = origin_authority(origin, &scheme);
  return authority.empty() ? "" : scheme + "://" + authority;
}

}  // namespace

bool constant_time_equal(std::string_view a, std::string_view b) {
  // every byte of `b` is visited whatever `a` holds; a length difference fails at the end
  unsigned diff = a.size() == b.size() ? 0u : 1u;
  for (std::size_t i = 0; i < b.size(); ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0u;
    diff |= x ^ static_cast<unsigned char>(b[i]);
  }
  return diff == 0;
}

std::vector<std::string_view> offered_subprotocols(std::string_view header) {
  std::vector<std::string_view> out;
  while (!header.empty()) {
    const auto comma = header.find(',');
    const std::string_view item = trim(header.substr(0, comma));
    if (!item.empty()) out.push_back(item);
    if (comma == std::string_view::npos) break;
    header.remove_prefix(comma + 1);
  }
  return out;
}

std::string query_parameter(std::string_view target, std::string_view name) {
  const auto q = target.find('?');
  if (q == std::string_view::npos) return "";
  std::string_view query = target.substr(q + 1);
  const auto hash = query.find('#');
  if (hash != std::string_view::npos) query = query.substr(0, hash);
  while (!query.empty()) {
    const auto amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    const auto eq = pair.find('=');
    if (percent_decode(pair.substr(0, eq)) == name) {
      return eq == std::string_view::npos ? std::string() : percent_decode(pair.substr(eq + 1));
    }
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return "";
}

bool token_presented(const Credentials& c, std::string_view expected) {
  if (expected.empty()) return true;
  bool ok = false;  // every form is checked, so timing does not tell which one was tried
  const std::string_view auth = trim(c.authorization);
  if (auth.size() > 7 && iequals(auth.substr(0, 7), "bearer ")) {
    ok |= constant_time_equal(trim(auth.substr(7)), expected);
  }
  for (const std::string_view p : offered_subprotocols(c.subprotocols)) {
    if (p.size() > kTokenSubprotocolPrefix.size() && p.substr(0, kTokenSubprotocolPrefix.size()) == kTokenSubprotocolPrefix) {
      ok |= constant_time_equal(p.substr(kTokenSubprotocolPrefix.size()), expected);
    }
  }
  const std::string q = query_parameter(c.target, "token");
  if (!q.empty()) ok |= constant_time_equal(q, expected);
  return ok;
}

std::string redact_target(std::string_view target) {
  const auto q = target.find('?');
  if (q == std::string_view::npos) return std::string(target);
  std::string out(target.substr(0, q + 1));
  std::string_view query = target.substr(q + 1);
  bool first = true;
  while (true) {
    const auto amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    if (!first) out += '&';
    first = false;
    const auto eq = pair.find('=');
    if (percent_decode(pair.substr(0, eq)) == "token") {
      out += std::string(pair.substr(0, eq)) + "=***";
    } else {
      out += pair;
    }
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return out;
}

OriginPolicy::OriginPolicy(std::string_view allowed) {
  for (const std::string_view item : offered_subprotocols(allowed)) {
    if (item == "*") {
      any_ = true;
      continue;
    }
    const std::string o = normalized_origin(item);
    if (o.empty()) {
      throw std::invalid_argument("'" + std::string(item) + "' is not an origin (scheme://host[:port])");
    }
    allowed_.push_back(o);
  }
}

bool OriginPolicy::allows(std::string_view origin, std::string_view host) const {
  origin = trim(origin);
  if (origin.empty()) return true;
  if (any_) return true;
  if (!allowed_.empty()) {
    const std::string o = normalized_origin(origin);
    return !o.empty() && std::find(allowed_.begin(), allowed_.end(), o) != allowed_.end();
  }
  const std::string oa = origin_authority(origin);
  return !oa.empty() && oa == host_authority(host);
}

}  // namespace biped::server
