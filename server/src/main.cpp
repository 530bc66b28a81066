// biped-server: the biped running simulation service. See --help and docs/protocol.md.

#include <sys/resource.h>

#include <iostream>

#include <spdlog/spdlog.h>

#include "biped/server/config.hpp"
#include "biped/server/server.hpp"

int main(int argc, char** argv) {
  biped::server::Config config;
  try {
    bool help = false;
    config = biped::server::parse_config(std::vector<std::string>(argv + 1, argv + argc), help);
    if (help) {
      std::cout << biped::server::config_help();
      return 0;
    }
  } catch (const biped::server::ConfigError& e) {
    std::cerr << "biped-server: " << e.what() << "\n";
    return 2;
  }
  const auto level = spdlog::level::from_str(config.log_level);
  if (level == spdlog::level::off && config.log_level != "off") {
    std::cerr << "biped-server: --log-level: unknown level '" << config.log_level << "'\n";
    return 2;
  }
  spdlog::set_level(level);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");
  // many connections need many descriptors: raise the soft limit to the hard one
  rlimit limit{};
  if (getrlimit(RLIMIT_NOFILE, &limit) == 0 && limit.rlim_cur < limit.rlim_max) {
    limit.rlim_cur = limit.rlim_max;
    setrlimit(RLIMIT_NOFILE, &limit);
  }
  try {
    biped::server::Server server(config);
    server.start();
    server.run(true);
  } catch (const std::exception& e) {
    spdlog::error("biped-server: {}", e.what());
    return 1;
  }
  return 0;
}
