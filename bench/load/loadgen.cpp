// biped-load: opens N WebSocket connections to a biped-server; each creates a real-time run and
// subscribes to it at a rate, then counts frames and their delay (the wall-clock time a frame
// arrives minus the time its simulated instant was due: wall_start_unix_s + sim_time). Reports
// frames/s, delay p50/p99/max, and the server's CPU and resident memory from its /metrics.
//
//   biped-load [--host 127.0.0.1] [--port 8080] [--connections 100] [--rate 30]
//              [--encoding json|binary] [--pacing realtime|afap] [--duration 20] [--warmup 5]

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <sys/resource.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <future>
#include <iostream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "biped/server/codec.hpp"

namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;
using biped::server::Encoding;
namespace v1 = biped::v1;

struct Options {
  std::string host = "127.0.0.1";
  std::string port = "8080";
  int connections = 100;
  double rate = 30.0;
  Encoding encoding = Encoding::kBinary;
  double duration = 20.0;
  double warmup = 5.0;
  bool afap = false;  // as-fast-as-possible runs instead of real-time ones
};

// The number after `key` in a flat JSON text, 0 when absent (proto3 JSON omits zeros).
double json_number(std::string_view text, std::string_view key) {
  const auto at = text.find(key);
  if (at == std::string_view::npos) return 0.0;
  return std::strtod(std::string(text.substr(at + key.size(), 32)).c_str(), nullptr);
}

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// Shared by every connection; touched only on the single io thread.
struct Stats {
  bool measuring = false;
  std::uint64_t frames = 0;
  std::uint64_t missed_max = 0;
  std::vector<double> delays_ms;
  std::vector<std::uint32_t> delay_second;  // the measuring second each delay fell in
  double measure_start = 0.0;               // unix time the measurement began
  int open = 0;
  int streaming = 0;
  int failed = 0;
};

class Connection : public std::enable_shared_from_this<Connection> {
 public:
  Connection(asio::io_context& ioc, const Options& o, Stats& stats)
      : o_(o), stats_(stats), resolver_(ioc), ws_(ioc) {}

  void start() {
    resolver_.async_resolve(o_.host, o_.port, [self = shared_from_this()](beast::error_code ec, tcp::resolver::results_type r) {
      if (ec) return self->fail("resolve", ec);
      asio::async_connect(self->ws_.next_layer(), r, [self](beast::error_code ec2, const tcp::endpoint&) {
        if (ec2) return self->fail("connect", ec2);
        self->ws_.async_handshake(self->o_.host + ":" + self->o_.port, "/ws", [self](beast::error_code ec3) {
          if (ec3) return self->fail("handshake", ec3);
          ++self->stats_.open;
          self->create();
        });
      });
    });
  }

 private:
  void send(const v1::ClientMessage& m) {
    out_ = biped::server::encode(m, o_.encoding);
    ws_.binary(o_.encoding == Encoding::kBinary);
    ws_.async_write(asio::buffer(out_), [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) self->fail("write", ec);
    });
  }

  void create() {
    v1::ClientMessage m;
    m.set_request_id("create");
    m.mutable_create_run()->set_scenario("steady");
    m.mutable_create_run()->set_duration_s(0.0);
    m.mutable_create_run()->set_pacing(o_.afap ? v1::PACING_AS_FAST_AS_POSSIBLE : v1::PACING_REALTIME);
    send(m);
    do_read();
  }

  void do_read() {
    ws_.async_read(buffer_, [self = shared_from_this()](beast::error_code ec, std::size_t) { self->on_read(ec); });
  }

  void on_read(beast::error_code ec) {
    if (ec) return fail("read", ec);
    const auto data = buffer_.data();
    const std::string_view bytes(static_cast<const char*>(data.data()), data.size());
    // a JSON frame: read the two numbers needed by hand, so that the client's JSON parsing
    // (protobuf's parser costs ~20 us a frame) does not become what is measured
    if (!ws_.got_binary() && bytes.substr(0, 9) == "{\"frame\":") {
      if (stats_.measuring) {
        ++stats_.frames;
        const double now = unix_now();
        stats_.delays_ms.push_back((now - (wall_start_ + json_number(bytes, "\"simTime\":"))) * 1000.0);
        stats_.delay_second.push_back(static_cast<std::uint32_t>(now - stats_.measure_start));
        stats_.missed_max = std::max<std::uint64_t>(stats_.missed_max,
                                                    static_cast<std::uint64_t>(json_number(bytes, "\"missed\":")));
      }
      buffer_.consume(buffer_.size());
      return do_read();
    }
    // a JSON event: counted by the server, not parsed here (protobuf's JSON parser would make
    // the load generator, not the server, what is measured)
    if (!ws_.got_binary() && bytes.substr(0, 9) == "{\"event\":") {
      buffer_.consume(buffer_.size());
      return do_read();
    }
    if (!biped::server::decode(bytes, ws_.got_binary() ? Encoding::kBinary : Encoding::kJson, msg_)) {
      return fail("decode", {});
    }
    buffer_.consume(buffer_.size());
    if (msg_.has_frame()) {
      if (stats_.measuring) {
        ++stats_.frames;
        const double now = unix_now();
        stats_.delays_ms.push_back((now - (wall_start_ + msg_.frame().sim_time())) * 1000.0);
        stats_.delay_second.push_back(static_cast<std::uint32_t>(now - stats_.measure_start));
        stats_.missed_max = std::max<std::uint64_t>(stats_.missed_max, msg_.frame().missed());
      }
    } else if (msg_.has_run_created()) {
      wall_start_ = msg_.run_created().run().wall_start_unix_s();
      v1::ClientMessage m;
      m.set_request_id("subscribe");
      m.mutable_subscribe()->set_run_id(msg_.run_created().run().run_id());
      m.mutable_subscribe()->set_max_rate_hz(o_.rate);
      send(m);
    } else if (msg_.has_subscribed()) {
      wall_start_ = msg_.subscribed().run().wall_start_unix_s();
      ++stats_.streaming;
    } else if (msg_.has_error()) {
      std::cerr << "biped-load: server error: " << msg_.error().code() << " " << msg_.error().message() << "\n";
      return fail("request", {});
    }
    do_read();
  }

  void fail(const char* what, beast::error_code ec) {
    if (failed_) return;
    failed_ = true;
    ++stats_.failed;
    if (stats_.failed <= 5) std::cerr << "biped-load: " << what << ": " << ec.message() << "\n";
  }

  const Options& o_;
  Stats& stats_;
  tcp::resolver resolver_;
  websocket::stream<tcp::socket> ws_;
  beast::flat_buffer buffer_;
  std::string out_;
  v1::ServerMessage msg_;
  double wall_start_ = 0.0;
  bool failed_ = false;
};

// GET /metrics and pick one value.
double server_metric(const Options& o, const std::string& name) {
  try {
    asio::io_context ioc;
    tcp::resolver resolver(ioc);
    tcp::socket socket(ioc);
    asio::connect(socket, resolver.resolve(o.host, o.port));
    http::request<http::empty_body> req{http::verb::get, "/metrics", 11};
    req.set(http::field::host, o.host);
    http::write(socket, req);
    beast::flat_buffer buffer;
    http::response<http::string_body> res;
    http::read(socket, buffer, res);
    const std::string needle = "\n" + name + " ";
    const auto at = res.body().find(needle);
    return at == std::string::npos ? -1.0 : std::stod(res.body().substr(at + needle.size()));
  } catch (const std::exception& e) {
    std::cerr << "biped-load: /metrics: " << e.what() << "\n";
    return -1.0;
  }
}

// CPU time of this process (every thread), s.
double own_cpu_seconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  auto s = [](const timeval& t) { return static_cast<double>(t.tv_sec) + static_cast<double>(t.tv_usec) * 1e-6; };
  return s(u.ru_utime) + s(u.ru_stime);
}

double percentile(std::vector<double>& v, double p) {
  if (v.empty()) return 0.0;
  const auto k = static_cast<size_t>(p * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
  return v[k];
}

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
      return argv[++i];
    };
    if (a == "--host") o.host = next();
    else if (a == "--port") o.port = next();
    else if (a == "--connections") o.connections = std::stoi(next());
    else if (a == "--rate") o.rate = std::stod(next());
    else if (a == "--duration") o.duration = std::stod(next());
    else if (a == "--warmup") o.warmup = std::stod(next());
    else if (a == "--pacing") {
      const std::string p = next();
      if (p != "realtime" && p != "afap") throw std::runtime_error("--pacing is realtime or afap");
      o.afap = p == "afap";
    } else if (a == "--encoding") {
      const std::string e = next();
      if (e != "json" && e != "binary") throw std::runtime_error("--encoding is json or binary");
      o.encoding = e == "json" ? Encoding::kJson : Encoding::kBinary;
    } else if (a == "--help" || a == "-h") {
      std::cout << "usage: biped-load [--host H] [--port P] [--connections N] [--rate HZ]\n"
                   "                  [--encoding json|binary] [--pacing realtime|afap]\n"
                   "                  [--duration S] [--warmup S]\n";
      std::exit(0);
    } else {
      throw std::runtime_error("unknown option " + a);
    }
  }
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  try {
    o = parse(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "biped-load: " << e.what() << "\n";
    return 2;
  }
  rlimit limit{};
  if (getrlimit(RLIMIT_NOFILE, &limit) == 0) {
    limit.rlim_cur = limit.rlim_max;
    setrlimit(RLIMIT_NOFILE, &limit);
  }
  const double rss_before = server_metric(o, "process_resident_memory_bytes");
  asio::io_context ioc;
  Stats stats;
  std::vector<std::shared_ptr<Connection>> connections;
  for (int i = 0; i < o.connections; ++i) {
    connections.push_back(std::make_shared<Connection>(ioc, o, stats));
    connections.back()->start();
  }
  auto work = asio::make_work_guard(ioc);
  std::thread io([&ioc] { ioc.run(); });
  auto post_sync = [&ioc](auto f) {
    std::promise<void> done;
    asio::post(ioc, [&] {
      f();
      done.set_value();
    });
    done.get_future().wait();
  };
  std::this_thread::sleep_for(std::chrono::duration<double>(o.warmup));
  int streaming = 0, failed = 0;
  post_sync([&] {
    streaming = stats.streaming;
    failed = stats.failed;
    stats.measure_start = unix_now();
    stats.measuring = true;
  });
  const double cpu0 = server_metric(o, "process_cpu_seconds_total");
  const double ticks0 = server_metric(o, "biped_sim_ticks_total");
  const auto t0 = std::chrono::steady_clock::now();
  const double own0 = own_cpu_seconds();
  std::this_thread::sleep_for(std::chrono::duration<double>(o.duration));
  Stats result;
  post_sync([&] {
    stats.measuring = false;
    result = stats;
  });
  const double window = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double own_cores = (own_cpu_seconds() - own0) / window;
  const double cpu1 = server_metric(o, "process_cpu_seconds_total");
  const double ticks1 = server_metric(o, "biped_sim_ticks_total");
  const double rss = server_metric(o, "process_resident_memory_bytes");
  const double dropped = server_metric(o, "biped_frames_dropped_total");
  const double lag = server_metric(o, "biped_pacer_lag_total");
  // (before the percentiles below reorder the delays)
  std::vector<double> per_second;
  if (!o.afap && !result.delays_ms.empty()) {
    // p99 of each second on its own: a tail made by a few bad seconds (a noisy machine) shows
    // as a worst second far above the median second
    std::vector<std::vector<double>> by_second;
    for (size_t i = 0; i < result.delays_ms.size(); ++i) {
      const size_t k = result.delay_second[i];
      if (k >= by_second.size()) by_second.resize(k + 1);
      by_second[k].push_back(result.delays_ms[i]);
    }
    std::vector<double> p99s;
    for (auto& v : by_second) {
      if (!v.empty()) p99s.push_back(percentile(v, 0.99));
    }
    std::vector<double> sorted = p99s;
    std::sort(sorted.begin(), sorted.end());
    const size_t over = static_cast<size_t>(std::count_if(p99s.begin(), p99s.end(), [](double d) { return d >= 50.0; }));
    per_second = {sorted[sorted.size() / 2], sorted.front(), sorted.back(), static_cast<double>(over),
                  static_cast<double>(sorted.size())};
  }
  std::printf("connections %d (streaming %d at warm-up end, failed %d), rate %.0f Hz, encoding %s\n", o.connections,
              streaming, result.failed, o.rate, o.encoding == Encoding::kJson ? "json" : "binary");
  std::printf("frames received %.0f/s (expected %.0f/s)\n", static_cast<double>(result.frames) / window,
              o.rate * o.connections);
  std::printf("simulated %.0f ms per wall second over all runs (%.1f x real time per run)\n",
              (ticks1 - ticks0) / window, (ticks1 - ticks0) / window / 1000.0 / std::max(1, o.connections));
  if (!o.afap) std::printf("frame delay ms: p50 %.2f  p99 %.2f  max %.2f  (%zu samples)\n", percentile(result.delays_ms, 0.5),
              percentile(result.delays_ms, 0.99),
              result.delays_ms.empty() ? 0.0 : *std::max_element(result.delays_ms.begin(), result.delays_ms.end()),
              result.delays_ms.size());
  if (!per_second.empty()) {
    std::printf("p99 of each second, ms: median %.2f  best %.2f  worst %.2f  (%.0f of %.0f seconds at 50 ms or more)\n",
                per_second[0], per_second[1], per_second[2], per_second[3], per_second[4]);
  }
  std::printf("server CPU %.2f cores, RSS %.1f MiB (%.1f KiB per run over the idle server), frames dropped %.0f, "
              "pacer slips %.0f, largest missed count %llu; load generator %.2f cores\n",
              (cpu1 - cpu0) / window, rss / 1048576.0, (rss - rss_before) / 1024.0 / std::max(1, o.connections),
              dropped, lag, static_cast<unsigned long long>(result.missed_max), own_cores);
  (void)failed;
  work.reset();
  ioc.stop();
  io.join();
  return result.failed == 0 ? 0 : 1;
}
