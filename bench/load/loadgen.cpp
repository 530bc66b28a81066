// biped-load: opens N WebSocket connections to a biped-server; each creates a real-time run and
// subscribes to it at a rate, then counts frames and their delay (the wall-clock time a frame
// arrives minus the time its simulated instant was due: wall_start_unix_s + sim_time). Reports
// frames/s, delay p50/p99/max, and the server's CPU and resident memory from its /metrics.
//
//   biped-load [--host 127.0.0.1] [--port 8080] [--connections 100] [--rate 30]
//              [--encoding json|binary] [--pacing realtime|afap] [--duration 20] [--warmup 5]
//              [--repeat 1]
// With --repeat N it measures N windows of --duration in a row on the same runs and reports each,
// then every figure's median, min and max over them.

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
  int repeat = 1;     // measurement windows of `duration` in a row, on the same runs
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
    else if (a == "--repeat") {
      o.repeat = std::stoi(next());
      if (o.repeat < 1 || o.repeat > 100) throw std::runtime_error("--repeat is 1 to 100 measurement windows");
    }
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
                   "                  [--duration S] [--warmup S] [--repeat N]\n"
                   "  --repeat N: N measurement windows of --duration in a row on the same runs, each\n"
                   "  reported, then the median, min and max of each figure over them\n";
      std::exit(0);
    } else {
      throw std::runtime_error("unknown option " + a);
    }
  }
  return o;
}


// One measurement window's figures.
struct Figures {
  double window = 0.0;         // s
  double frames_per_s = 0.0;
  double sim_ms_per_s = 0.0;   // simulated ms per wall second over all runs
  bool delays = false;
  double p50 = 0.0, p99 = 0.0, max = 0.0;  // frame delay, ms
  std::size_t samples = 0;
  bool per_second = false;
  double p99_second_median = 0.0, p99_second_best = 0.0, p99_second_worst = 0.0;
  double seconds_over = 0.0, seconds = 0.0;  // seconds whose p99 reached 50 ms, of all
  double server_cores = 0.0, rss = 0.0, rss_per_run_kib = 0.0, dropped = 0.0, lag = 0.0;
  std::uint64_t missed_max = 0;
  double own_cores = 0.0;
  int failed = 0;
};

template <class PostSync>
Figures measure(const Options& o, Stats& stats, PostSync& post_sync, double rss_before) {
  post_sync([&] {
    stats.frames = 0;
    stats.missed_max = 0;
    stats.delays_ms.clear();
    stats.delay_second.clear();
    stats.measure_start = unix_now();
    stats.measuring = true;
  });
  const double cpu0 = server_metric(o, "process_cpu_seconds_total");
  const double ticks0 = server_metric(o, "biped_sim_ticks_total");
  const double dropped0 = server_metric(o, "biped_frames_dropped_total");
  const double lag0 = server_metric(o, "biped_pacer_lag_total");
  const auto t0 = std::chrono::steady_clock::now();
  const double own0 = own_cpu_seconds();
  std::this_thread::sleep_for(std::chrono::duration<double>(o.duration));
  Stats result;
  post_sync([&] {
    stats.measuring = false;
    result = stats;
  });
  Figures f;
  f.window = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  f.own_cores = (own_cpu_seconds() - own0) / f.window;
  const double cpu1 = server_metric(o, "process_cpu_seconds_total");
  const double ticks1 = server_metric(o, "biped_sim_ticks_total");
  f.rss = server_metric(o, "process_resident_memory_bytes");
  f.dropped = server_metric(o, "biped_frames_dropped_total") - dropped0;
  f.lag = server_metric(o, "biped_pacer_lag_total") - lag0;
  f.server_cores = (cpu1 - cpu0) / f.window;
  f.rss_per_run_kib = (f.rss - rss_before) / 1024.0 / std::max(1, o.connections);
  f.frames_per_s = static_cast<double>(result.frames) / f.window;
  f.sim_ms_per_s = (ticks1 - ticks0) / f.window;
  f.missed_max = result.missed_max;
  f.failed = result.failed;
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
    std::sort(p99s.begin(), p99s.end());
    f.per_second = true;
    f.p99_second_median = p99s[p99s.size() / 2];
    f.p99_second_best = p99s.front();
    f.p99_second_worst = p99s.back();
    f.seconds_over = static_cast<double>(std::count_if(p99s.begin(), p99s.end(), [](double d) { return d >= 50.0; }));
    f.seconds = static_cast<double>(p99s.size());
    f.delays = true;
    f.samples = result.delays_ms.size();
    f.max = *std::max_element(result.delays_ms.begin(), result.delays_ms.end());
    f.p50 = percentile(result.delays_ms, 0.5);
    f.p99 = percentile(result.delays_ms, 0.99);
  }
  return f;
}

void print(const Options& o, const Figures& f, int streaming) {
  std::printf("connections %d (streaming %d at warm-up end, failed %d), rate %.0f Hz, encoding %s\n", o.connections,
              streaming, f.failed, o.rate, o.encoding == Encoding::kJson ? "json" : "binary");
  std::printf("frames received %.0f/s (expected %.0f/s)\n", f.frames_per_s, o.rate * o.connections);
  std::printf("simulated %.0f ms per wall second over all runs (%.1f x real time per run)\n", f.sim_ms_per_s,
              f.sim_ms_per_s / 1000.0 / std::max(1, o.connections));
  if (f.delays) {
    std::printf("frame delay ms: p50 %.2f  p99 %.2f  max %.2f  (%zu samples)\n", f.p50, f.p99, f.max, f.samples);
  }
  if (f.per_second) {
    std::printf("p99 of each second, ms: median %.2f  best %.2f  worst %.2f  (%.0f of %.0f seconds at 50 ms or more)\n",
                f.p99_second_median, f.p99_second_best, f.p99_second_worst, f.seconds_over, f.seconds);
  }
  std::printf("server CPU %.2f cores, RSS %.1f MiB (%.1f KiB per run over the idle server), frames dropped %.0f, "
              "pacer slips %.0f, largest missed count %llu; load generator %.2f cores\n",
              f.server_cores, f.rss / 1048576.0, f.rss_per_run_kib, f.dropped, f.lag,
              static_cast<unsigned long long>(f.missed_max), f.own_cores);
}

// median (min-max) of one figure over the repetitions
void print_spread(const char* name, const std::vector<Figures>& reps, double Figures::*field, const char* unit) {
  std::vector<double> v;
  for (const Figures& f : reps) v.push_back(f.*field);
  std::sort(v.begin(), v.end());
  const double median = v.size() % 2 == 1 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
  std::printf("  %-28s median %8.2f  min %8.2f  max %8.2f %s  [", name, median, v.front(), v.back(), unit);
  for (size_t i = 0; i < reps.size(); ++i) std::printf("%s%.2f", i == 0 ? "" : " ", reps[i].*field);
  std::printf("]\n");
}

void print_summary(const std::vector<Figures>& reps) {
  std::printf("=== over %zu repetitions (median, min, max; then each repetition in order)\n", reps.size());
  if (reps.front().delays) {
    print_spread("frame delay p99", reps, &Figures::p99, "ms");
    print_spread("frame delay p50", reps, &Figures::p50, "ms");
    print_spread("per-second p99, median", reps, &Figures::p99_second_median, "ms");
    print_spread("seconds with p99 >= 50 ms", reps, &Figures::seconds_over, "s");
  }
  print_spread("frames received", reps, &Figures::frames_per_s, "/s");
  print_spread("server CPU", reps, &Figures::server_cores, "cores");
  print_spread("load generator CPU", reps, &Figures::own_cores, "cores");
  int below = 0;
  for (const Figures& f : reps) below += f.delays && f.p99 < 50.0 ? 1 : 0;
  if (reps.front().delays) std::printf("  p99 under 50 ms in %d of %zu repetitions\n", below, reps.size());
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
  int streaming = 0;
  post_sync([&] { streaming = stats.streaming; });
  std::vector<Figures> reps;
  int failed = 0;
  for (int rep = 0; rep < o.repeat; ++rep) {
    const Figures f = measure(o, stats, post_sync, rss_before);
    failed = std::max(failed, f.failed);
    if (o.repeat > 1) std::printf("--- repetition %d of %d\n", rep + 1, o.repeat);
    print(o, f, streaming);
    reps.push_back(f);
  }
  if (o.repeat > 1) print_summary(reps);
  work.reset();
  ioc.stop();
  io.join();
  return failed == 0 ? 0 : 1;
}
