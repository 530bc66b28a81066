// bipedctl: a command-line client for biped-server. One subcommand per thing a researcher does
// from a shell script; every failure ends with a one-line message on stderr and an exit code
// from the table in `bipedctl --help` (and docs/clients.md), so scripts can branch on it.

#include <google/protobuf/util/json_util.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "biped/v1/biped.pb.h"
#include "biped/client/transport.hpp"

namespace v1 = biped::v1;
using namespace std::chrono_literals;

namespace {

// ---- exit codes (documented in kUsage and docs/clients.md) ----
constexpr int kExitOk = 0;
constexpr int kExitIo = 1;          // a local file could not be read or written
constexpr int kExitUsage = 2;       // bad command line
constexpr int kExitConnection = 3;  // server down, connection lost, no reply in time
constexpr int kExitRefused = 4;     // the server refused the request (error code printed)
constexpr int kExitNotFound = 5;    // unknown run, subscription or sweep
constexpr int kExitFell = 6;        // the run fell (create, follow)
constexpr int kExitCancelled = 7;   // the sweep was cancelled before it finished
constexpr int kExitInterrupted = 130;

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};
struct IoError : std::runtime_error {
  using std::runtime_error::runtime_error;
};
/// An Error reply, with the server's code and field.
struct ServerError : std::runtime_error {
  ServerError(std::string c, const std::string& m, std::string f)
      : std::runtime_error(m), code(std::move(c)), field(std::move(f)) {}
  std::string code;
  std::string field;
};
/// The run reached an end the caller asked to hear about (exit code carried).
struct Outcome {
  int code;
};

std::atomic<bool> g_interrupted{false};
extern "C" void on_signal(int) { g_interrupted = true; }

const char* kUsage = R"(usage: bipedctl [--url ws://HOST:PORT/ws] [--token T] [--owner-token O] [--binary]
                [--timeout S] SUBCOMMAND [ARGS] [--help]

Talks to a running biped-server over its WebSocket API (docs/protocol.md).

global options (before the subcommand):
  --url URL      server WebSocket URL (default $BIPED_URL or ws://127.0.0.1:8080/ws)
  --token T      sent as "Authorization: Bearer T" (default $BIPED_TOKEN)
  --owner-token O  presented in the hello: this connection acts for (and takes back the runs
                 of) owner O, 16 to 128 of A-Z a-z 0-9 _ - (default $BIPED_OWNER_TOKEN)
  --binary       protobuf binary frames instead of JSON text frames
  --timeout S    longest wait for a reply, s (default 30)

subcommands:
  hello                       server information (limits, scenarios, parameters) as JSON
  list [--json]               the runs, one per line: id status scenario sim_time steps mean_speed
                              pacing controller changed (the parameters off the defaults)
  get RUN                     one run's state as JSON
  create [SCENARIO] ...       create a run and stay with it until it ends (prints its id first)
  fork RUN ...                create a copy of a going run (the demo: steer a copy), as create
  follow RUN ...              stream a run's frames as CSV (and its events)
  set RUN KEY=VALUE...        change parameters live (all together or none)
  control RUN ACTION          pause | resume | step | reset | stop | delete
  pause|resume|step|reset|stop|delete RUN   the same as 'control RUN ACTION'
  sweep [FILE] ...            run a sweep on the server and write its table as CSV
  cancel-sweep SWEEP          cancel a running sweep
  download RUN ...            a run's trajectory CSV or summary JSON
'bipedctl SUBCOMMAND --help' describes each one.

exit codes:
  0  success
  1  a local file could not be read or written
  2  bad command line
  3  the server cannot be reached, the connection was lost, or no reply came in time
  4  the server refused the request; stderr: "bipedctl: CODE: MESSAGE [field FIELD]"
  5  no such run, subscription or sweep (code unknown_run, ...; HTTP 404 for downloads)
  6  the run fell (create, follow)
  7  the sweep was cancelled before it finished
  130 interrupted (Ctrl-C); a run 'create' or 'fork' made is stopped
)";

const std::map<std::string, std::string> kHelp = {
    {"hello",
     "usage: bipedctl hello\n"
     "  Prints the server's HelloReply as JSON; its ownerToken is the token this connection\n"
     "  held (--owner-token's, or a new one the server issued).\n"},
    {"list",
     "usage: bipedctl list [--json]\n"
     "  One line per run, tab-separated: id status scenario sim_time steps mean_speed pacing.\n"
     "  --json   the ListRunsReply as JSON instead\n"},
    {"get", "usage: bipedctl get RUN\n  Prints the run's RunInfo (with every parameter) as JSON.\n"},
    {"create",
     "usage: bipedctl create [SCENARIO] [--set KEY=VALUE]... [--duration S] [--integrator NAME]\n"
     "                       [--fork-of RUN] [--realtime | --speed X | --afap] [--paused] [--key K]\n"
     "                       [--csv FILE] [--rate HZ] [--summary FILE] [--json] [--quiet]\n"
     "  Creates a run (SCENARIO defaults to steady) and prints its id on the first line of\n"
     "  standard output. The run belongs to this connection's owner token: --owner-token's, or\n"
     "  one the server issues, printed on standard error (unless --quiet). create stays\n"
     "  connected until the run ends (finished, fell, stopped or deleted by anyone), then\n"
     "  prints one line: id status sim_time steps mean_speed. Ctrl-C stops the run. Should the\n"
     "  connection be lost, the run goes on for the server's orphan grace (then pauses); a\n"
     "  connection presenting the token ('bipedctl --owner-token O follow RUN') takes it back.\n"
     "  --set KEY=VALUE  override a parameter (repeatable; keys of 'bipedctl hello')\n"
     "  --duration S     simulated seconds (0: open-ended; default: the scenario's)\n"
     "  --integrator N   rk4 or dopri5\n"
     "  --fork-of RUN    a copy of the going run RUN at its current state (the same trajectory\n"
     "                   so far), its scenario, parameters, integrator and duration: leave\n"
     "                   SCENARIO, --set, --duration and --integrator out ('bipedctl fork RUN')\n"
     "  --realtime       real-time pacing (default); --speed X: X times real time;\n"
     "  --afap           as fast as possible\n"
     "  --paused         create it paused at t = 0, a fork at the time it was copied (resume it\n"
     "                   with 'bipedctl resume RUN')\n"
     "  --key K          idempotency key, per owner: a retry with the same key and owner token\n"
     "                   joins the existing run (give --owner-token to retry from another\n"
     "                   bipedctl); another request under the same key is refused (conflict)\n"
     "  --csv FILE       record the run's frames as CSV while it goes (see 'follow'); an --afap\n"
     "                   run outruns any reader, so its stream skips frames ('missed' counts\n"
     "                   them): use 'download' for every tick\n"
     "  --rate HZ        frames per second for --csv (default 100)\n"
     "  --summary FILE   download the run's summary JSON when it ends\n"
     "  --json           print the final RunInfo as JSON instead of the status line\n"
     "  --quiet          print only the run id\n"
     "  Exit 0 when the run finished or was stopped, 6 when it fell.\n"},
    {"fork",
     "usage: bipedctl fork RUN [--realtime | --speed X | --afap] [--paused] [--key K]\n"
     "                     [--csv FILE] [--rate HZ] [--summary FILE] [--json] [--quiet]\n"
     "  The same as 'bipedctl create --fork-of RUN': a copy of the going run RUN at its current\n"
     "  state, owned by this connection's owner, which may steer it (the server's demo run may\n"
     "  only be watched: fork it to steer a copy). Prints the fork's id first and stays with it\n"
     "  until it ends, as create.\n"},
    {"follow",
     "usage: bipedctl follow RUN [--rate HZ] [--csv FILE] [--events] [--count N] [--for S]\n"
     "  Subscribes to RUN and writes its frames as CSV (standard output or FILE): sim_time,seq,\n"
     "  missed,cm_x,cm_z,vx,vz,grf_x,grf_z,phase,stance_leg,pitch,eri,steps. Stops when the\n"
     "  run ends, after N frames or after S seconds of wall time.\n"
     "  --rate HZ     frames per second of wall time at the run's pace (default 30)\n"
     "  --events      also print each event, one line on standard error: event TYPE t=...\n"
     "  Exit 0 when done, 6 when the run fell while followed.\n"},
    {"set",
     "usage: bipedctl set RUN KEY=VALUE [KEY=VALUE]...\n"
     "  Changes live parameters together between two ticks (or none, on any error). A value\n"
     "  that reads as a number is sent as one, anything else as text (controller=regulated).\n"
     "  Prints: RUN t=EFFECTIVE_SIM_TIME KEY=VALUE...\n"},
    {"control",
     "usage: bipedctl control RUN ACTION [--steps N]\n"
     "  ACTION: pause, resume, step (a paused run advances N ticks of 1 ms, default 1), reset\n"
     "  (back to t = 0), stop (ends it; it stays downloadable), delete (removes it).\n"
     "  Prints: RUN status sim_time.\n"},
    {"sweep",
     "usage: bipedctl sweep [FILE] [--scenario S] [--set KEY=VALUE]... [--grid KEY=V1,V2,...]...\n"
     "                      [--duration S] [--speed-window S] [--settle-steps N] [--shard i/N]\n"
     "                      [--out FILE] [--quiet]\n"
     "  Runs a sweep on the server's workers and writes its table (docs/sweeps.md) as CSV to\n"
     "  FILE or standard output: the same bytes as 'biped-sim sweep' of the same sweep file.\n"
     "  FILE is a sweep file (JSON); without it the sweep is built from the options, each\n"
     "  --grid adding an axis (the last varies fastest). Options given with FILE override it\n"
     "  (--set adds to its \"set\", --grid replaces its grid or points).\n"
     "  Progress (points done of total) goes to standard error unless --quiet.\n"
     "  Ctrl-C cancels the sweep. Exit 7 when it was cancelled (by anyone).\n"},
    {"cancel-sweep",
     "usage: bipedctl cancel-sweep SWEEP\n  Cancels a running sweep (id from 'sweep' progress).\n"},
    {"download",
     "usage: bipedctl download RUN [--summary] [--out FILE]\n"
     "  The run's trajectory (GET /runs/RUN/trajectory.csv), or with --summary its summary\n"
     "  JSON, to FILE or standard output. Exit 5 for an unknown run, 4 for any other refusal.\n"},
};

std::string help_for(const std::string& sub) {
  auto it = kHelp.find(sub);
  return it == kHelp.end() ? std::string(kUsage) : it->second;
}

// ---- small helpers ----

std::pair<std::string, std::string> split_kv(const std::string& kv, const char* what) {
  const auto eq = kv.find('=');
  if (eq == std::string::npos || eq == 0) {
    throw UsageError(std::string(what) + " expects KEY=VALUE, got '" + kv + "'");
  }
  return {kv.substr(0, eq), kv.substr(eq + 1)};
}

std::optional<double> as_number(const std::string& text) {
  if (text.empty()) return std::nullopt;
  char* end = nullptr;
  const double v = std::strtod(text.c_str(), &end);
  if (*end != '\0') return std::nullopt;
  return v;
}

double parse_double(const std::string& text, const char* flag, double lo, double hi) {
  const auto v = as_number(text);
  if (!v || !std::isfinite(*v) || *v < lo || *v > hi) {
    std::ostringstream m;
    m << flag << " expects a number in [" << lo << ", " << hi << "], got '" << text << "'";
    throw UsageError(m.str());
  }
  return *v;
}

void set_value(v1::ParamValue& p, const std::string& key, const std::string& value) {
  p.set_key(key);
  if (auto n = as_number(value)) {
    p.set_number(*n);
  } else {
    p.set_text(value);
  }
}

std::string lower_status(v1::RunStatus s) {
  std::string n = v1::RunStatus_Name(s);
  const std::string prefix = "RUN_STATUS_";
  if (n.rfind(prefix, 0) == 0) n = n.substr(prefix.size());
  for (char& c : n) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return n;
}

std::string short_name(const std::string& enum_name, const std::string& prefix) {
  return enum_name.rfind(prefix, 0) == 0 ? enum_name.substr(prefix.size()) : enum_name;
}

bool run_ended(v1::RunStatus s) {
  return s == v1::RUN_STATUS_FINISHED || s == v1::RUN_STATUS_FALLEN || s == v1::RUN_STATUS_STOPPED ||
         s == v1::RUN_STATUS_INTERRUPTED;
}

std::string to_json(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::util::JsonPrintOptions o;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

std::string num(double v) {
  if (!std::isfinite(v)) return std::isnan(v) ? "nan" : (v > 0 ? "inf" : "-inf");
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw IoError("cannot read '" + path + "'");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

/// Standard output or a file, flushed on close.
class Output {
 public:
  explicit Output(const std::string& path) {
    if (!path.empty()) {
      file_.open(path, std::ios::binary | std::ios::trunc);
      if (!file_) throw IoError("cannot write '" + path + "'");
      path_ = path;
    }
  }
  std::ostream& stream() { return path_.empty() ? std::cout : file_; }
  void finish() {
    stream().flush();
    if (!stream()) throw IoError("writing '" + (path_.empty() ? std::string("stdout") : path_) + "' failed");
  }

 private:
  std::ofstream file_;
  std::string path_;
};

// ---- the API over one connection ----

struct Globals {
  std::string url = "ws://127.0.0.1:8080/ws";
  std::string token;
  /// Presented in the hello when not empty (--owner-token, $BIPED_OWNER_TOKEN).
  std::string owner_token;
  bool binary = false;
  std::chrono::milliseconds timeout = 30s;
};

class Api {
 public:
  explicit Api(const Globals& g)
      : g_(g), url_(parse_url_checked(g.url)), conn_(url_, {g.token, g.timeout}) {}

  static biped::client::Url parse_url_checked(const std::string& text) {
    try {
      return biped::client::parse_url(text);
    } catch (const std::invalid_argument& e) {
      throw UsageError(e.what());
    }
  }

  /// Sends `m` and returns the reply with its request id; stream messages that arrive
  /// meanwhile are kept for next(). Throws ServerError for an Error reply.
  v1::ServerMessage request(v1::ClientMessage m, bool interruptible = true) {
    m.set_request_id(std::to_string(next_id_++));
    send(m);
    const auto deadline = std::chrono::steady_clock::now() + g_.timeout;
    for (;;) {
      auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left <= 0ms) throw biped::client::ConnectionError("no reply from the server within the timeout");
      auto msg = read(std::min(left, std::chrono::milliseconds(200)));
      if (g_interrupted && interruptible) throw Outcome{kExitInterrupted};
      if (!msg) continue;
      if (msg->request_id() == m.request_id()) {
        if (msg->has_error()) throw ServerError(msg->error().code(), msg->error().message(), msg->error().field());
        return *msg;
      }
      if (msg->request_id().empty()) stream_.push_back(std::move(*msg));
    }
  }

  /// Says hello, presenting --owner-token if given; afterwards owner_token() is the token this
  /// connection holds.
  v1::HelloReply hello() {
    v1::ClientMessage m;
    m.mutable_hello()->set_client_name("bipedctl");
    m.mutable_hello()->set_owner_token(g_.owner_token);
    v1::HelloReply reply = request(m).hello();
    owner_token_ = reply.owner_token();
    return reply;
  }
  /// Empty until hello().
  const std::string& owner_token() const { return owner_token_; }

  /// The next stream message (frame, event, sweep progress or result), or nothing after
  /// `timeout`.
  std::optional<v1::ServerMessage> next(std::chrono::milliseconds timeout) {
    if (!stream_.empty()) {
      v1::ServerMessage m = std::move(stream_.front());
      stream_.pop_front();
      return m;
    }
    for (;;) {
      auto msg = read(timeout);
      if (!msg) return std::nullopt;
      if (msg->request_id().empty()) return msg;
    }
  }

  void close() { conn_.close(); }
  const biped::client::Url& url() const { return url_; }

 private:
  void send(const v1::ClientMessage& m) {
    std::string data;
    if (g_.binary) {
      m.SerializeToString(&data);
    } else {
      data = to_json(m);
    }
    conn_.send(data, g_.binary);
  }

  std::optional<v1::ServerMessage> read(std::chrono::milliseconds timeout) {
    auto raw = conn_.read(timeout);
    if (!raw) return std::nullopt;
    v1::ServerMessage m;
    if (raw->binary) {
      if (!m.ParseFromString(raw->data)) throw biped::client::ConnectionError("the server sent an undecodable binary message");
    } else {
      google::protobuf::util::JsonParseOptions o;
      o.ignore_unknown_fields = true;  // a newer server may send more
      if (!google::protobuf::util::JsonStringToMessage(raw->data, &m, o).ok()) {
        throw biped::client::ConnectionError("the server sent undecodable JSON: " + raw->data.substr(0, 200));
      }
    }
    return m;
  }

  Globals g_;
  biped::client::Url url_;
  biped::client::WsConnection conn_;
  std::deque<v1::ServerMessage> stream_;
  long next_id_ = 1;
  std::string owner_token_;
};

// ---- argument walking ----

class Args {
 public:
  Args(std::vector<std::string> a, std::string sub) : a_(std::move(a)), sub_(std::move(sub)) {}
  bool done() const { return i_ >= a_.size(); }
  std::string next() { return a_[i_++]; }
  std::string value(const std::string& flag) {
    if (done()) throw UsageError(sub_ + ": " + flag + " needs a value");
    return next();
  }
  [[noreturn]] void unknown(const std::string& a) const {
    throw UsageError(sub_ + ": unknown option '" + a + "' (see 'bipedctl " + sub_ + " --help')");
  }
  [[noreturn]] void extra(const std::string& a) const {
    throw UsageError(sub_ + ": unexpected argument '" + a + "' (see 'bipedctl " + sub_ + " --help')");
  }

 private:
  std::vector<std::string> a_;
  std::string sub_;
  size_t i_ = 0;
};

bool is_flag(const std::string& a) { return a.size() > 1 && a[0] == '-' && !as_number(a); }

// ---- frames as CSV ----

const char* kFrameHeader = "sim_time,seq,missed,cm_x,cm_z,vx,vz,grf_x,grf_z,phase,stance_leg,pitch,eri,steps";

std::string frame_row(const v1::Frame& f) {
  std::string s = num(f.sim_time()) + "," + std::to_string(f.seq()) + "," + std::to_string(f.missed()) + "," +
                  num(f.cm().x()) + "," + num(f.cm().z()) + "," + num(f.cm_velocity().x()) + "," +
                  num(f.cm_velocity().z()) + "," + num(f.grf().x()) + "," + num(f.grf().z()) + "," +
                  (f.phase() == v1::PHASE_STANCE ? "stance" : "flight") + "," +
                  std::to_string(f.stance_leg()) + "," + num(f.pitch()) + "," + num(f.eri()) + "," +
                  std::to_string(f.steps());
  return s;
}

std::string event_line(const v1::Event& e) {
  std::string s = "event " + short_name(v1::EventType_Name(e.type()), "EVENT_TYPE_") + " run=" + e.run_id() +
                  " t=" + num(e.sim_time());
  if (!e.reason().empty()) s += " reason=" + e.reason();
  if (!e.key().empty()) s += " " + e.key() + "=" + num(e.value());
  if (e.has_step()) s += " eri=" + num(e.step().eri()) + " vx=" + num(e.step().vx_i());
  return s;
}

// What ends a followed run, or nothing.
std::optional<int> end_of_run(const v1::Event& e) {
  switch (e.type()) {
    case v1::EVENT_TYPE_FALL: return kExitFell;
    case v1::EVENT_TYPE_FINISHED:
    case v1::EVENT_TYPE_STOPPED:
    case v1::EVENT_TYPE_DELETED: return kExitOk;
    default: return std::nullopt;
  }
}

// ---- subcommands ----

int cmd_hello(Api& api, Args&) {
  std::cout << to_json(api.hello()) << "\n";
  return kExitOk;
}

int cmd_list(Api& api, Args& args) {
  bool json = false;
  while (!args.done()) {
    const std::string a = args.next();
    if (a == "--json") json = true;
    else if (is_flag(a)) args.unknown(a);
    else args.extra(a);
  }
  v1::ClientMessage m;
  m.mutable_list_runs();
  const v1::ServerMessage r = api.request(m);
  if (json) {
    std::cout << to_json(r.runs()) << "\n";
    return kExitOk;
  }
  std::cout << "id\tstatus\tscenario\tsim_time\tsteps\tmean_speed\tpacing\tcontroller\tchanged\n";
  for (const v1::RunInfo& run : r.runs().runs()) {
    // the parameters that differ from the server's defaults, key=value separated by commas
    std::string changed;
    for (const v1::ParamValue& p : run.changed_params()) {
      changed += (changed.empty() ? "" : ",") + p.key() + "=" + (p.has_text() ? p.text() : num(p.number()));
    }
    std::cout << run.run_id() << "\t" << lower_status(run.status()) << "\t" << run.scenario() << "\t"
              << num(run.sim_time()) << "\t" << run.step_count() << "\t" << num(run.mean_speed()) << "\t"
              << short_name(v1::Pacing_Name(run.pacing()), "PACING_") << "\t"
              << (run.controller().empty() ? "-" : run.controller()) << "\t" << (changed.empty() ? "-" : changed)
              << "\n";
  }
  return kExitOk;
}

std::string need_run(Args& args, const std::string& sub) {
  if (args.done()) throw UsageError(sub + " needs a RUN id (see 'bipedctl list')");
  const std::string run = args.next();
  if (is_flag(run)) throw UsageError(sub + " needs a RUN id before '" + run + "'");
  return run;
}

int cmd_get(Api& api, Args& args) {
  const std::string run = need_run(args, "get");
  if (!args.done()) args.extra(args.next());
  v1::ClientMessage m;
  m.mutable_get_run()->set_run_id(run);
  std::cout << to_json(api.request(m).run().run()) << "\n";
  return kExitOk;
}

// Streams `run_id` to `out` (CSV) until it ends, `count` frames, or `for_s` of wall time.
int stream_run(Api& api, const std::string& run_id, double rate, std::ostream* out, bool events,
               long count, double for_s) {
  v1::ClientMessage m;
  m.mutable_subscribe()->set_run_id(run_id);
  m.mutable_subscribe()->set_max_rate_hz(rate);
  const v1::ServerMessage r = api.request(m);
  const std::string sub = r.subscribed().subscription_id();
  const bool already_ended = run_ended(r.subscribed().run().status());
  if (out) *out << kFrameHeader << "\n";
  long frames = 0;
  const auto start = std::chrono::steady_clock::now();
  for (;;) {
    if (g_interrupted) return kExitInterrupted;
    if (for_s > 0 && std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() >= for_s) {
      return kExitOk;
    }
    auto msg = api.next(100ms);
    if (!msg) {
      if (already_ended && frames > 0) return r.subscribed().run().status() == v1::RUN_STATUS_FALLEN ? kExitFell : kExitOk;
      continue;
    }
    if (msg->has_frame() && msg->frame().subscription_id() == sub) {
      if (out) *out << frame_row(msg->frame()) << "\n";
      if (count > 0 && ++frames >= count) return kExitOk;
      if (count <= 0) ++frames;
    } else if (msg->has_event() && msg->event().subscription_id() == sub) {
      if (events) std::cerr << event_line(msg->event()) << "\n";
      if (auto end = end_of_run(msg->event())) return *end;
    }
  }
}

int cmd_follow(Api& api, Args& args) {
  const std::string run = need_run(args, "follow");
  double rate = 30, for_s = 0;
  long count = 0;
  bool events = false;
  std::string csv;
  while (!args.done()) {
    const std::string a = args.next();
    if (a == "--rate") rate = parse_double(args.value(a), "--rate", 1e-3, 1e6);
    else if (a == "--csv") csv = args.value(a);
    else if (a == "--events") events = true;
    else if (a == "--count") count = static_cast<long>(parse_double(args.value(a), "--count", 1, 1e12));
    else if (a == "--for") for_s = parse_double(args.value(a), "--for", 1e-3, 1e9);
    else if (is_flag(a)) args.unknown(a);
    else args.extra(a);
  }
  Output out(csv);
  const int code = stream_run(api, run, rate, &out.stream(), events, count, for_s);
  out.finish();
  return code;
}

// What create does once its run exists, as its options say.
struct Stay {
  std::optional<Output> csv;  // the frames, recorded while the run goes
  double rate = 100;          // frames per second for `csv`
  bool stay_paused = false;   // asked for --paused (the run is created paused for `csv` anyway)
  std::string summary;        // a file for the summary JSON at the end
  bool json = false;
  bool quiet = false;
};

// The rest of create: records the run's frames while it goes, waits for its end, prints it.
int stay_with(Api& api, const Globals& g, const v1::ServerMessage& created, Stay& stay) {
  const std::string id = created.run_created().run().run_id();
  std::optional<Output>& out = stay.csv;
  int code = kExitOk;
  if (out) {
    v1::ClientMessage s;
    s.mutable_subscribe()->set_run_id(id);
    s.mutable_subscribe()->set_max_rate_hz(stay.rate);
    const v1::ServerMessage sub = api.request(s);
    if (!stay.stay_paused && created.run_created().run().status() == v1::RUN_STATUS_PAUSED &&
        !created.run_created().existing()) {
      v1::ClientMessage resume;
      resume.mutable_control_run()->set_run_id(id);
      resume.mutable_control_run()->set_action(v1::CONTROL_ACTION_RESUME);
      api.request(resume);
    }
    std::ostream& o = out->stream();
    o << kFrameHeader << "\n";
    const std::string sub_id = sub.subscribed().subscription_id();
    for (bool end = run_ended(sub.subscribed().run().status()); !end;) {
      if (g_interrupted) throw Outcome{kExitInterrupted};
      auto msg = api.next(100ms);
      if (!msg) continue;
      if (msg->has_frame() && msg->frame().subscription_id() == sub_id) o << frame_row(msg->frame()) << "\n";
      if (msg->has_event() && msg->event().subscription_id() == sub_id && end_of_run(msg->event())) end = true;
    }
    out->finish();
  }
  // wait for the end: poll the run (cheap, and sees a stop or delete by another client)
  v1::RunInfo last = created.run_created().run();
  while (!run_ended(last.status())) {
    api.next(200ms);  // nothing is subscribed here: this only waits
    if (g_interrupted) throw Outcome{kExitInterrupted};
    v1::ClientMessage q;
    q.mutable_get_run()->set_run_id(id);
    try {
      last = api.request(q).run().run();
    } catch (const ServerError& e) {
      if (e.code == "unknown_run") break;  // deleted by another client
      throw;
    }
  }
  if (last.status() == v1::RUN_STATUS_FALLEN) code = kExitFell;
  if (!stay.summary.empty()) {
    const auto r = biped::client::http_get(api.url(), "/runs/" + id + "/summary.json", g.token, g.timeout);
    if (r.status != 200) throw ServerError("http_" + std::to_string(r.status), r.body, "");
    Output s(stay.summary);
    s.stream() << r.body;
    s.finish();
  }
  if (stay.json) {
    std::cout << to_json(last) << "\n";
  } else if (!stay.quiet) {
    std::cout << id << "\t" << lower_status(last.status()) << "\t" << num(last.sim_time()) << "\t"
              << last.step_count() << "\t" << num(last.mean_speed())
              << (last.outcome().empty() ? "" : "\t" + last.outcome()) << "\n";
  }
  return code;
}

// Stops `run_id` (the run this command made) as it is interrupted, then passes the interruption on.
[[noreturn]] void stop_interrupted(Api& api, const std::string& run_id) {
  v1::ClientMessage stop;
  stop.mutable_control_run()->set_run_id(run_id);
  stop.mutable_control_run()->set_action(v1::CONTROL_ACTION_STOP);
  try {
    api.request(stop, false);
  } catch (const ServerError&) {
    // it ended meanwhile
  } catch (const biped::client::ConnectionError&) {
    // the server will pause it once its owner has been away for the grace
  }
  throw Outcome{kExitInterrupted};
}

int cmd_create(Api& api, Args& args, const Globals& g, bool fork) {
  v1::ClientMessage m;
  v1::CreateRunRequest& c = *m.mutable_create_run();
  if (fork) c.set_fork_of(need_run(args, "fork"));
  Stay stay;
  std::string csv;
  bool scenario_set = false;
  while (!args.done()) {
    const std::string a = args.next();
    if (a == "--set") {
      auto [k, v] = split_kv(args.value(a), "--set");
      set_value(*c.add_params(), k, v);
    } else if (a == "--duration") {
      c.set_duration_s(parse_double(args.value(a), "--duration", 0, 1e9));
    } else if (a == "--integrator") {
      c.set_integrator(args.value(a));
    } else if (a == "--fork-of") {
      c.set_fork_of(args.value(a));
    } else if (a == "--realtime") {
      c.set_pacing(v1::PACING_REALTIME);
    } else if (a == "--speed") {
      c.set_pacing(v1::PACING_MULTIPLE);
      c.set_speed(parse_double(args.value(a), "--speed", 0, 1e12));
    } else if (a == "--afap") {
      c.set_pacing(v1::PACING_AS_FAST_AS_POSSIBLE);
    } else if (a == "--paused") {
      c.set_start_paused(true);
    } else if (a == "--key") {
      c.set_client_key(args.value(a));
    } else if (a == "--csv") {
      csv = args.value(a);
    } else if (a == "--rate") {
      stay.rate = parse_double(args.value(a), "--rate", 1e-3, 1e6);
    } else if (a == "--summary") {
      stay.summary = args.value(a);
    } else if (a == "--json") {
      stay.json = true;
    } else if (a == "--quiet") {
      stay.quiet = true;
    } else if (is_flag(a)) {
      args.unknown(a);
    } else if (!scenario_set && !fork) {
      c.set_scenario(a);
      scenario_set = true;
    } else {
      args.extra(a);
    }
  }
  if (!csv.empty()) stay.csv.emplace(csv);
  // record from the start (t = 0, or a fork's time of copy): create paused, subscribe, then
  // resume (unless asked to stay paused)
  stay.stay_paused = c.start_paused();
  if (stay.csv) c.set_start_paused(true);
  // the owner token the run will belong to: --owner-token's (presented already), or the server's
  if (api.owner_token().empty()) api.hello();
  const v1::ServerMessage created = api.request(m);
  const std::string id = created.run_created().run().run_id();
  std::cout << id << std::endl;
  if (g.owner_token.empty() && !stay.quiet) {
    std::cerr << id << ": owner token " << api.owner_token() << "; 'bipedctl --owner-token "
              << api.owner_token() << " follow " << id << "' takes it back if this connection is lost\n";
  }
  try {
    return stay_with(api, g, created, stay);
  } catch (const Outcome& o) {
    if (o.code == kExitInterrupted) stop_interrupted(api, id);
    throw;
  }
}

int cmd_set(Api& api, Args& args) {
  const std::string run = need_run(args, "set");
  v1::ClientMessage m;
  m.mutable_set_params()->set_run_id(run);
  while (!args.done()) {
    const std::string a = args.next();
    if (is_flag(a)) args.unknown(a);
    auto [k, v] = split_kv(a, "set");
    set_value(*m.mutable_set_params()->add_params(), k, v);
  }
  if (m.set_params().params_size() == 0) throw UsageError("set needs at least one KEY=VALUE");
  const v1::SetParamsReply r = api.request(m).params_set();
  std::cout << r.run_id() << " t=" << num(r.effective_sim_time());
  for (const v1::ParamValue& p : r.params()) {
    std::cout << " " << p.key() << "=" << (p.value_case() == v1::ParamValue::kText ? p.text() : num(p.number()));
  }
  std::cout << "\n";
  return kExitOk;
}

int cmd_control(Api& api, Args& args, std::string action) {
  const std::string run = need_run(args, action.empty() ? "control" : action);
  std::uint32_t steps = 0;
  while (!args.done()) {
    const std::string a = args.next();
    if (a == "--steps") steps = static_cast<std::uint32_t>(parse_double(args.value(a), "--steps", 1, 4e9));
    else if (is_flag(a)) args.unknown(a);
    else if (action.empty()) action = a;
    else args.extra(a);
  }
  static const std::map<std::string, v1::ControlAction> actions = {
      {"pause", v1::CONTROL_ACTION_PAUSE}, {"resume", v1::CONTROL_ACTION_RESUME},
      {"step", v1::CONTROL_ACTION_STEP},   {"reset", v1::CONTROL_ACTION_RESET},
      {"stop", v1::CONTROL_ACTION_STOP},   {"delete", v1::CONTROL_ACTION_DELETE}};
  auto it = actions.find(action);
  if (it == actions.end()) {
    throw UsageError("control needs an ACTION: pause, resume, step, reset, stop or delete" +
                     (action.empty() ? std::string() : " (got '" + action + "')"));
  }
  v1::ClientMessage m;
  m.mutable_control_run()->set_run_id(run);
  m.mutable_control_run()->set_action(it->second);
  m.mutable_control_run()->set_steps(steps);
  const v1::RunInfo r = api.request(m).controlled().run();
  std::cout << r.run_id() << "\t" << (action == "delete" ? std::string("deleted") : lower_status(r.status()))
            << "\t" << num(r.sim_time()) << "\n";
  return kExitOk;
}

// A JSON string: quotes and backslashes escaped, control characters as \u00XX (kept, so that
// the server names them in its error rather than the client dropping them).
std::string json_string(const std::string& v) {
  std::string s = "\"";
  for (char ch : v) {
    const auto u = static_cast<unsigned char>(ch);
    if (ch == '"' || ch == '\\') {
      s += '\\';
      s += ch;
    } else if (u < 0x20) {
      static constexpr char kHex[] = "0123456789abcdef";
      s += "\\u00";
      s += kHex[u >> 4];
      s += kHex[u & 0xF];
    } else {
      s += ch;
    }
  }
  return s + "\"";
}

// Minimal JSON for the sweep file built from the command line: numbers kept as typed, anything
// else a string.
std::string json_value(const std::string& v) {
  if (auto n = as_number(v); n && std::isfinite(*n)) return v;
  return json_string(v);
}

std::vector<std::string> split_commas(const std::string& text) {
  std::vector<std::string> out;
  std::string cur;
  for (char ch : text) {
    if (ch == ',') {
      out.push_back(cur);
      cur.clear();
    } else {
      cur += ch;
    }
  }
  out.push_back(cur);
  return out;
}

// Merges command-line options into a sweep file's JSON text (or builds one). The server's
// parser (the same as biped-sim's) does the validation; this only assembles text.
std::string build_sweep(const std::string& file_text, const std::string& scenario,
                        const std::vector<std::pair<std::string, std::string>>& sets,
                        const std::vector<std::pair<std::string, std::vector<std::string>>>& grid,
                        const std::map<std::string, std::string>& numbers) {
  if (!file_text.empty() && scenario.empty() && sets.empty() && grid.empty() && numbers.empty()) {
    return file_text;  // exactly the file, so the table matches biped-sim's of the same file
  }
  if (!file_text.empty()) {
    throw UsageError("sweep: give either FILE or --scenario/--set/--grid/... (merging into a file is not supported)");
  }
  if (grid.empty()) throw UsageError("sweep: without FILE, at least one --grid KEY=V1,V2,... is needed");
  // appended piece by piece (g++ 12 warns falsely about temporaries joined with +)
  std::string j = "{\"scenario\":";
  j += json_string(scenario.empty() ? "steady" : scenario);
  if (!sets.empty()) {
    j += ",\"set\":{";
    for (size_t i = 0; i < sets.size(); ++i) {
      if (i > 0) j += ',';
      j += json_string(sets[i].first);
      j += ':';
      j += json_value(sets[i].second);
    }
    j += '}';
  }
  for (const auto& [k, v] : numbers) {
    j += ',';
    j += json_string(k);
    j += ':';
    j += v;
  }
  j += ",\"grid\":[";
  for (size_t i = 0; i < grid.size(); ++i) {
    if (i > 0) j += ',';
    j += "{\"key\":";
    j += json_string(grid[i].first);
    j += ",\"values\":[";
    for (size_t k = 0; k < grid[i].second.size(); ++k) {
      if (k > 0) j += ',';
      j += json_value(grid[i].second[k]);
    }
    j += "]}";
  }
  j += "]}";
  return j;
}

int cmd_sweep(Api& api, Args& args) {
  std::string file, scenario, out_path, shard;
  std::vector<std::pair<std::string, std::string>> sets;
  std::vector<std::pair<std::string, std::vector<std::string>>> grid;
  std::map<std::string, std::string> numbers;
  bool quiet = false;
  while (!args.done()) {
    const std::string a = args.next();
    if (a == "--scenario") scenario = args.value(a);
    else if (a == "--set") sets.push_back(split_kv(args.value(a), "--set"));
    else if (a == "--grid") {
      auto [k, v] = split_kv(args.value(a), "--grid");
      grid.emplace_back(k, split_commas(v));
    } else if (a == "--duration") numbers["duration"] = num(parse_double(args.value(a), "--duration", 0, 1e9));
    else if (a == "--speed-window") numbers["speed_window"] = num(parse_double(args.value(a), "--speed-window", 0, 1e9));
    else if (a == "--settle-steps") numbers["settle_steps"] = num(parse_double(args.value(a), "--settle-steps", 0, 1e9));
    else if (a == "--shard") shard = args.value(a);
    else if (a == "--out") out_path = args.value(a);
    else if (a == "--quiet") quiet = true;
    else if (is_flag(a)) args.unknown(a);
    else if (file.empty()) file = a;
    else args.extra(a);
  }
  const std::string spec = build_sweep(file.empty() ? "" : read_file(file), scenario, sets, grid, numbers);
  Output out(out_path);
  v1::ClientMessage m;
  m.mutable_sweep()->set_spec_json(spec);
  m.mutable_sweep()->set_shard(shard);
  const v1::SweepStarted started = api.request(m).sweep_started();
  const std::string id = started.sweep_id();
  if (!quiet) std::cerr << "sweep " << id << ": " << started.total() << " points\n";
  bool cancel_sent = false;
  for (;;) {
    if (g_interrupted && !cancel_sent) {
      v1::ClientMessage c;
      c.mutable_cancel_sweep()->set_sweep_id(id);
      try {
        api.request(c, false);
      } catch (const ServerError&) {
        // it finished meanwhile: its result follows
      }
      cancel_sent = true;
    }
    auto msg = api.next(200ms);
    if (!msg) continue;
    if (msg->has_sweep_progress() && msg->sweep_progress().sweep_id() == id) {
      if (!quiet) std::cerr << "\rsweep " << id << ": " << msg->sweep_progress().done() << "/" << msg->sweep_progress().total() << " points" << std::flush;
    } else if (msg->has_sweep_result() && msg->sweep_result().sweep_id() == id) {
      const v1::SweepResult& r = msg->sweep_result();
      if (!quiet) {
        std::cerr << "\rsweep " << id << ": " << r.done() << "/" << r.total() << " points in " << num(r.wall_s())
                  << " s" << (r.cancelled() ? " (cancelled)" : "") << "\n";
      }
      out.stream() << r.table_csv();
      out.finish();
      if (cancel_sent) return kExitInterrupted;
      return r.cancelled() ? kExitCancelled : kExitOk;
    }
  }
}

int cmd_cancel_sweep(Api& api, Args& args) {
  if (args.done()) throw UsageError("cancel-sweep needs a SWEEP id");
  const std::string id = args.next();
  if (!args.done()) args.extra(args.next());
  v1::ClientMessage m;
  m.mutable_cancel_sweep()->set_sweep_id(id);
  const v1::CancelSweepReply r = api.request(m).sweep_cancelled();
  std::cout << r.sweep_id() << "\tcancelled\t" << r.done() << "/" << r.total() << "\n";
  return kExitOk;
}

int cmd_download(const Globals& g, Args& args) {
  const std::string run = need_run(args, "download");
  bool summary = false;
  std::string out_path;
  while (!args.done()) {
    const std::string a = args.next();
    if (a == "--summary") summary = true;
    else if (a == "--csv") summary = false;
    else if (a == "--out") out_path = args.value(a);
    else if (is_flag(a)) args.unknown(a);
    else args.extra(a);
  }
  for (char ch : run) {
    if (!std::isalnum(static_cast<unsigned char>(ch)) && ch != '-' && ch != '_') {
      throw UsageError("download: '" + run + "' is not a run id");
    }
  }
  const biped::client::Url url = Api::parse_url_checked(g.url);
  const std::string target = "/runs/" + run + (summary ? "/summary.json" : "/trajectory.csv");
  const auto r = biped::client::http_get(url, target, g.token, g.timeout);
  if (r.status == 404) throw ServerError("unknown_run", "no run '" + run + "' (HTTP 404 for " + target + ")", "runId");
  if (r.status != 200) {
    std::string body = r.body;
    while (!body.empty() && body.back() == '\n') body.pop_back();
    throw ServerError("http_" + std::to_string(r.status), body, "");
  }
  Output out(out_path);
  out.stream() << r.body;
  out.finish();
  return kExitOk;
}

int dispatch(const Globals& g, const std::string& sub, Args& args) {
  if (sub == "download") return cmd_download(g, args);
  static const std::vector<std::string> known = {"hello",  "list",   "get",   "create", "fork",  "follow",
                                                 "set",    "control", "pause", "resume", "step",  "reset",
                                                 "stop",   "delete", "sweep", "cancel-sweep"};
  if (std::find(known.begin(), known.end(), sub) == known.end()) {
    throw UsageError("unknown subcommand '" + sub + "' (see 'bipedctl --help')");
  }
  Api api(g);
  // a given owner token first, so that every request acts for that owner
  if (!g.owner_token.empty() && sub != "hello") api.hello();
  int code = kExitOk;
  if (sub == "hello") code = cmd_hello(api, args);
  else if (sub == "list") code = cmd_list(api, args);
  else if (sub == "get") code = cmd_get(api, args);
  else if (sub == "create") code = cmd_create(api, args, g, false);
  else if (sub == "fork") code = cmd_create(api, args, g, true);
  else if (sub == "follow") code = cmd_follow(api, args);
  else if (sub == "set") code = cmd_set(api, args);
  else if (sub == "control") code = cmd_control(api, args, "");
  else if (sub == "sweep") code = cmd_sweep(api, args);
  else if (sub == "cancel-sweep") code = cmd_cancel_sweep(api, args);
  else code = cmd_control(api, args, sub);
  api.close();
  return code;
}

int run_main(int argc, char** argv) {
  Globals g;
  if (const char* u = std::getenv("BIPED_URL"); u && *u) g.url = u;
  if (const char* t = std::getenv("BIPED_TOKEN"); t && *t) g.token = t;
  if (const char* o = std::getenv("BIPED_OWNER_TOKEN"); o && *o) g.owner_token = o;
  int i = 1;
  for (; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw UsageError(a + " needs a value");
      return argv[++i];
    };
    if (a == "--url") g.url = value();
    else if (a == "--token") g.token = value();
    else if (a == "--owner-token") g.owner_token = value();
    else if (a == "--binary") g.binary = true;
    else if (a == "--json") g.binary = false;
    else if (a == "--timeout") {
      g.timeout = std::chrono::milliseconds(static_cast<long>(parse_double(value(), "--timeout", 0.001, 86400) * 1000));
    } else if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (is_flag(a)) {
      throw UsageError("unknown option '" + a + "' (see 'bipedctl --help')");
    } else {
      break;
    }
  }
  if (i >= argc) throw UsageError("a SUBCOMMAND is needed (see 'bipedctl --help')");
  const std::string sub = argv[i++];
  std::vector<std::string> rest(argv + i, argv + argc);
  for (const std::string& a : rest) {
    if (a == "--help" || a == "-h") {
      std::cout << help_for(sub);
      return kExitOk;
    }
  }
  Args args(rest, sub);
  return dispatch(g, sub, args);
}

}  // namespace

int main(int argc, char** argv) {
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  std::signal(SIGPIPE, SIG_IGN);
  try {
    return run_main(argc, argv);
  } catch (const Outcome& o) {
    if (o.code == kExitInterrupted) std::cerr << "bipedctl: interrupted\n";
    return o.code;
  } catch (const UsageError& e) {
    std::cerr << "bipedctl: usage: " << e.what() << "\n";
    return kExitUsage;
  } catch (const IoError& e) {
    std::cerr << "bipedctl: io: " << e.what() << "\n";
    return kExitIo;
  } catch (const biped::client::ConnectionError& e) {
    std::cerr << "bipedctl: connection: " << e.what() << "\n";
    return kExitConnection;
  } catch (const ServerError& e) {
    std::cerr << "bipedctl: " << e.code << ": " << e.what() << (e.field.empty() ? "" : " [field " + e.field + "]") << "\n";
    const bool not_found = e.code == "unknown_run" || e.code == "unknown_subscription" || e.code == "unknown_sweep";
    return not_found ? kExitNotFound : kExitRefused;
  }
}
