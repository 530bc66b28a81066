#pragma once
// Owners: who a run belongs to. A run belongs to an owner token, not to the connection that
// made it: every connection holds one token (issued at its first use, or brought in its hello
// to take an earlier connection's runs back), and a token is "away" once its last connection
// has closed. What happens to an away owner's runs (the grace period, then a pause) is the
// manager's; this only keeps the two maps. Thread-safe.

#include <cstdint>
#include <mutex>
#include <string>
#include <unordered_map>

namespace biped::server {

class Owners {
 public:
  /// A fresh token: 128 random bits as 32 hex digits.
  static std::string issue();
  /// Empty when `token` is one a client may bring (16 to 128 of A-Z a-z 0-9 _ -), otherwise
  /// what is wrong with it.
  static std::string check(const std::string& token);

  /// The token `connection` holds, issued on its first use.
  std::string token_of(std::uint64_t connection);
  /// `connection` holds `token` from now on. Returns the token it held before (empty if none)
  /// when no other connection holds that one any more: that owner is now away.
  std::string attach(std::uint64_t connection, const std::string& token);
  /// `connection` has closed. Returns its token when no other connection holds it (the owner
  /// is away), empty otherwise.
  std::string detach(std::uint64_t connection);
  /// True while some open connection holds `token`.
  bool present(const std::string& token) const;

 private:
  mutable std::mutex mu_;
  std::unordered_map<std::uint64_t, std::string> token_of_;
  std::unordered_map<std::string, int> connections_;  // open connections per token
};

}  // namespace biped::server
