#include "owners.hpp"

#include <random>

namespace biped::server {

std::string Owners::issue() {
  static thread_local std::random_device device;
  static constexpr char kHex[] = "0123456789abcdef";
  std::string token;
  token.reserve(32);
  for (int word = 0; word < 4; ++word) {
    std::uint32_t bits = device();
    for (int i = 0; i < 8; ++i, bits >>= 4) token.push_back(kHex[bits & 0xf]);
  }
  return token;
}

std::string Owners::check(const std::string& token) {
  if (token.size() < 16 || token.size() > 128) {
    return "an owner token has 16 to 128 characters, this one " + std::to_string(token.size());
  }
  for (const char c : token) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
                    c == '-';
    if (!ok) return "an owner token is made of A-Z a-z 0-9 _ - only";
  }
  return {};
}

std::string Owners::token_of(std::uint64_t connection) {
  std::lock_guard lock(mu_);
  auto it = token_of_.find(connection);
  if (it != token_of_.end()) return it->second;
  std::string token = issue();
  token_of_.emplace(connection, token);
  ++connections_[token];
  return token;
}

std::string Owners::attach(std::uint64_t connection, const std::string& token) {
  std::lock_guard lock(mu_);
  std::string away;
  auto it = token_of_.find(connection);
  if (it != token_of_.end()) {
    if (it->second == token) return away;
    auto held = connections_.find(it->second);
    if (held != connections_.end() && --held->second == 0) {
      connections_.erase(held);
      away = it->second;
    }
    it->second = token;
  } else {
    token_of_.emplace(connection, token);
  }
  ++connections_[token];
  return away;
}

std::string Owners::detach(std::uint64_t connection) {
  std::lock_guard lock(mu_);
  auto it = token_of_.find(connection);
  if (it == token_of_.end()) return {};
  std::string token = std::move(it->second);
  token_of_.erase(it);
  auto held = connections_.find(token);
  if (held != connections_.end() && --held->second == 0) {
    connections_.erase(held);
    return token;
  }
  return {};
}

bool Owners::present(const std::string& token) const {
  std::lock_guard lock(mu_);
  return connections_.count(token) != 0;
}

}  // namespace biped::server
