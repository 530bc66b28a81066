#pragma once
// The Foxglove WebSocket session: a connection of the Foxglove protocol (foxglove/ws-protocol,
// subprotocols foxglove.websocket.v1 and foxglove.sdk.v1), beside /ws on the same application
// (SessionHost), the same access checks, limits and queues. The protocol's bytes are
// foxglove_protocol.hpp's; this file maps them onto runs.
//
// What a client sees:
// - serverInfo (capabilities parameters, parametersSubscribe, services, time), the services
//   createRun, controlRun and analyze (biped.v1 request and reply messages, protobuf), and an advertise
//   of each run's five channels (biped/mcap/channels.hpp: the same topics and schemas as an
//   MCAP recording). The run list is looked at every kRunPoll: a new run is advertised, a
//   removed one unadvertised (a run made by this connection's createRun at once).
// - A subscription to any of a run's channels subscribes this connection to the run's stream
//   (binary frames and events, through the mailbox like /ws) at the run's `rate`, 30 Hz unless
//   the client sets the parameter /runs/{id}/rate. Each frame becomes a message on each
//   subscribed frame channel (state, grf, scene) and each event one on events (and step, for a
//   completed step), written in one OutboundQueue subscription per Foxglove subscription, so a
//   slow reader loses old frames (newest wins) exactly as on /ws. The server's time (binary
//   0x02) is the simulated time of the run subscribed to last, sent with its frames.
// - Parameters are the runs' parameters, /runs/{id}/{key}, as in RunInfo.params; setParameters
//   is a SetParams request of /ws (live keys, at the run's next tick) answered with
//   parameterValues; subscribeParameterUpdates sends a parameterValues whenever a watched value
//   changes (looked at every kRunPoll).
// - Every refused message gets a status message of level error naming the problem; a refused
//   service call a serviceCallFailure. The connection carries on.
//
// The writer is /ws's (ws_session_impl.hpp explains the window rule): the same batches, the
// same WriteGate, the same OutboundQueue; only the messages differ.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "biped/mcap/channels.hpp"
#include "biped/server/codec.hpp"
#include "biped/server/foxglove_protocol.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/sweeps.hpp"
#include "net/mailbox.hpp"
#include "net/outbound_queue.hpp"
#include "net/session_host.hpp"
#include "net/stream_ops.hpp"
#include "net/write_gate.hpp"

namespace biped::server::net {
namespace fox = biped::server::foxglove;

/// A frame of the wire as the core has it, for the scene: the feet from the hip, leg angles and
/// lengths (the stance foot as sent).
biped::Frame core_frame(const v1::Frame& f);

template <class Stream>
class FoxgloveSession : public std::enable_shared_from_this<FoxgloveSession<Stream>>,
                        public StreamSink,
                        public StreamTarget,
                        public SweepSink,
                        public Closable {
  using beast_error = boost::beast::error_code;

 public:
  FoxgloveSession(SessionHost& host, std::uint64_t id, Stream&& stream, std::string subprotocol)
      : host_(host),
        limits_(host.limits()),
        metrics_(host.metrics()),
        id_(id),
        subprotocol_(std::move(subprotocol)),
        mailbox_(host.mailbox_for(boost::asio::query(stream.get_executor(), boost::asio::execution::context))),
        ws_(WriteGate<Stream>(std::move(stream))),
        queue_(limits_, metrics_),
        window_timer_(ws_.get_executor()),
        poll_timer_(ws_.get_executor()) {}

  void run(boost::beast::http::request<boost::beast::http::string_body> req) {
    namespace websocket = boost::beast::websocket;
    metrics_.sessions.fetch_add(1, std::memory_order_relaxed);
    websocket::stream_base::timeout t{};
    t.handshake_timeout = std::chrono::seconds(30);
    t.idle_timeout = std::chrono::milliseconds(static_cast<long>(limits_.idle_timeout_s * 1000));
    t.keep_alive_pings = true;
    ws_.set_option(t);
    ws_.set_option(websocket::stream_base::decorator([p = subprotocol_](websocket::response_type& res) {
      res.set(boost::beast::http::field::server, "biped-server");
      res.set(boost::beast::http::field::sec_websocket_protocol, p);
    }));
    ws_.read_message_max(0);  // the cap is the session's (ws_session_impl.hpp says why)
    ws_.auto_fragment(false);
    limit_unsent(boost::beast::get_lowest_layer(ws_), kUnsentBytes);
    ws_.next_layer().on_beast_write_done([weak = this->weak_from_this(), executor = ws_.get_executor()] {
      boost::asio::post(executor, [weak] {
        if (auto self = weak.lock()) self->maybe_write();
      });
    });
    ws_.async_accept(req, boost::beast::bind_front_handler(&FoxgloveSession::on_accept, this->shared_from_this()));
  }

  // StreamSink: from worker threads, through the io thread's mailbox.
  void push_frame(std::uint64_t sub, std::shared_ptr<const std::string> body, std::uint32_t seq,
                  bool counted) override {
    mailbox_.push_frame(this->shared_from_this(), sub, std::move(body), seq, counted);
  }
  void push_event(std::uint64_t sub, const v1::Event& event, bool counted) override {
    mailbox_.push_event(this->shared_from_this(), sub, event, counted);
  }

  // StreamTarget: on this session's io thread.
  void deliver_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body, std::uint32_t seq,
                     bool) override {
    auto it = streams_.find(sub);
    if (it == streams_.end() || finished_) return;
    RunState& run = runs_.at(it->second);
    v1::Frame frame;
    if (!frame.ParseFromString(*body)) return;
    run.sim_time = frame.sim_time();
    const std::uint64_t t = mcap::sim_time_ns(frame.sim_time());
    std::optional<biped::Frame> core;
    for (const auto& [client_id, s] : subscriptions_) {
      if (s.run_id != it->second) continue;
      switch (s.channel) {
        case mcap::RunChannel::kState:
          push_message(s, client_id, t, *body, seq);
          break;
        case mcap::RunChannel::kGrf: {
          if (!core) core = core_frame(frame);
          v1::GroundReaction grf;
          mcap::to_proto(*core, grf);
          push_message(s, client_id, t, grf.SerializeAsString(), seq);
          break;
        }
        case mcap::RunChannel::kScene: {
          if (!core) core = core_frame(frame);
          ::foxglove::SceneUpdate scene;
          mcap::scene(*core, model_, run.terrain.get(), scene);
          push_message(s, client_id, t, scene.SerializeAsString(), seq);
          break;
        }
        default:
          break;
      }
    }
    if (it->second == watched_run_) {
      queue_.push_frame(kTimeQueue, std::make_shared<const std::string>(fox::time(t)), seq);
    }
  }

  void deliver_event(std::uint64_t sub, v1::Event&& event, bool) override {
    auto it = streams_.find(sub);
    if (it == streams_.end() || finished_) return;
    const std::string run_id = it->second;
    if (event.type() == v1::EVENT_TYPE_DELETED) {
      // the run's stream has ended: the next look at the run list unadvertises it
      runs_.at(run_id).stream = 0;
      streams_.erase(it);
      return;
    }
    const std::uint64_t t = mcap::sim_time_ns(event.sim_time());
    event.set_run_id(run_id);
    for (const auto& [client_id, s] : subscriptions_) {
      if (s.run_id != run_id) continue;
      if (s.channel == mcap::RunChannel::kEvents) {
        push_message(s, client_id, t, event.SerializeAsString(), ++event_seq_);
      } else if (s.channel == mcap::RunChannel::kStep && event.type() == v1::EVENT_TYPE_STEP_COMPLETE &&
                 event.has_step()) {
        push_message(s, client_id, t, event.step().SerializeAsString(), ++event_seq_);
      }
    }
  }

  void deliveries_done() override { maybe_write(); }

  // SweepSink: a controlRun STEP answered from its worker; an analysis' progress and result.
  void push_sweep(const v1::ServerMessage& message, Encoding) override {
    boost::asio::post(ws_.get_executor(), [self = this->shared_from_this(), message] {
      if (self->finished_) return;
      if (message.has_analysis_result()) {
        auto analysis = self->pending_analyses_.find(message.analysis_result().analysis_id());
        if (analysis == self->pending_analyses_.end()) return;
        const auto [service, call_id] = analysis->second;
        self->pending_analyses_.erase(analysis);
        return self->answer_call(service, call_id, message);
      }
      auto call = self->pending_calls_.find(message.request_id());
      if (call == self->pending_calls_.end()) return;
      const auto [service, call_id] = call->second;
      self->pending_calls_.erase(call);
      self->answer_call(service, call_id, message);
    });
  }

  void close_for_shutdown() override {
    boost::asio::post(ws_.get_executor(), [self = this->shared_from_this()] {
      self->closing_ = true;
      self->queue_.stop_streams();
      self->maybe_write();
    });
  }

 private:
  struct RunState {
    std::uint32_t first_channel = 0;  // its kRunChannelCount channels from here
    std::uint64_t stream = 0;         // this connection's subscription to the run, 0: none
    double rate_hz = kDefaultRateHz;
    double sim_time = 0.0;
    std::shared_ptr<const Terrain> terrain;
    google::protobuf::RepeatedPtrField<v1::ParamValue> params;
  };
  struct Subscription {
    std::string run_id;
    mcap::RunChannel channel = mcap::RunChannel::kState;
    std::uint64_t queue_id = 0;
  };
  enum Service : std::uint32_t { kCreateRun = 1, kControlRun = 2, kAnalyze = 3 };

  void on_accept(beast_error ec) {
    if (ec) {
      spdlog::info("connection {} foxglove handshake failed: {}", id_, ec.message());
      return finish();
    }
    spdlog::info("connection {} foxglove websocket open ({})", id_, subprotocol_);
    queue_.add_raw_subscription(kTimeQueue, "", kDefaultRateHz);
    send_text(fox::server_info("biped-server", {"parameters", "parametersSubscribe", "services", "time"},
                               std::to_string(id_), {{"subprotocol", subprotocol_}}));
    send_text(fox::advertise_services(services()));
    refresh_runs();
    poll();
    do_read();
  }

  static std::vector<fox::Service> services() {
    auto service = [](std::uint32_t id, std::string name, const google::protobuf::Descriptor& req,
                      const google::protobuf::Descriptor& rep) {
      return fox::Service{id,
                          std::move(name),
                          req.full_name(),
                          req.full_name(),
                          mcap::descriptor_set(req),
                          rep.full_name(),
                          mcap::descriptor_set(rep)};
    };
    return {service(kCreateRun, "createRun", *v1::CreateRunRequest::descriptor(), *v1::CreateRunReply::descriptor()),
            service(kControlRun, "controlRun", *v1::ControlRunRequest::descriptor(),
                    *v1::ControlRunReply::descriptor()),
            service(kAnalyze, "analyze", *v1::AnalyzeRequest::descriptor(), *v1::AnalysisResult::descriptor())};
  }

  void poll() {
    poll_timer_.expires_after(kRunPoll);
    poll_timer_.async_wait([weak = this->weak_from_this()](beast_error ec) {
      auto self = weak.lock();
      if (ec || !self || self->finished_ || self->closing_) return;
      self->refresh_runs();
      self->maybe_write();
      self->poll();
    });
  }

  // ---- runs and channels ----

  void refresh_runs() {
    v1::ClientMessage list;
    list.mutable_list_runs();
    std::optional<v1::ServerMessage> reply;
    try {
      reply = host_.handle_request(list, Encoding::kBinary, source());
    } catch (const std::exception& e) {
      spdlog::warn("connection {} foxglove run list failed: {}", id_, e.what());
      return;
    }
    if (!reply || !reply->has_runs()) return;
    std::vector<fox::Channel> added;
    std::set<std::string> present;
    for (const v1::RunInfo& info : reply->runs().runs()) {
      present.insert(info.run_id());
      auto [it, inserted] = runs_.try_emplace(info.run_id());
      RunState& run = it->second;
      if (!inserted) continue;
      run.first_channel = next_channel_;
      next_channel_ += mcap::kRunChannelCount;
      run.sim_time = info.sim_time();
      if (info.terrain_size() >= 2) {
        std::vector<Eigen::Vector2d> vertices;
        for (const v1::Vec2& v : info.terrain()) vertices.emplace_back(v.x(), v.z());
        try {
          run.terrain = std::make_shared<const Terrain>(std::move(vertices));
        } catch (const std::exception&) {
          // a profile the run was made with is valid; drawn flat if not
        }
      }
      for (int c = 0; c < mcap::kRunChannelCount; ++c) {
        const auto channel = static_cast<mcap::RunChannel>(c);
        added.push_back(fox::Channel{run.first_channel + static_cast<std::uint32_t>(c), mcap::topic(channel, info.run_id()),
                                     mcap::kMessageEncoding, mcap::schema_name(channel), mcap::schema_data(channel),
                                     mcap::kSchemaEncoding});
      }
    }
    std::vector<std::uint32_t> removed;
    for (auto it = runs_.begin(); it != runs_.end();) {
      if (present.count(it->first) != 0) {
        ++it;
        continue;
      }
      for (int c = 0; c < mcap::kRunChannelCount; ++c) removed.push_back(it->second.first_channel + static_cast<std::uint32_t>(c));
      for (auto s = subscriptions_.begin(); s != subscriptions_.end();) {
        if (s->second.run_id == it->first) {
          queue_.remove_subscription(s->second.queue_id);
          s = subscriptions_.erase(s);
        } else {
          ++s;
        }
      }
      end_stream(it->first, it->second);
      if (watched_run_ == it->first) watched_run_.clear();
      it = runs_.erase(it);
    }
    if (!removed.empty()) send_text(fox::unadvertise(removed));
    // a connection made before the runs may advertise many: in pieces of bounded size
    for (std::size_t from = 0; from < added.size(); from += kChannelsPerAdvertise) {
      const auto to = std::min(added.size(), from + kChannelsPerAdvertise);
      send_text(fox::advertise(std::vector<fox::Channel>(added.begin() + static_cast<long>(from),
                                                         added.begin() + static_cast<long>(to))));
    }
    send_parameter_updates();
  }

  // The run and channel of an advertised channel id, or null.
  const std::string* run_of_channel(std::uint32_t channel, mcap::RunChannel& kind) const {
    for (const auto& [run_id, run] : runs_) {
      if (channel >= run.first_channel && channel < run.first_channel + mcap::kRunChannelCount) {
        kind = static_cast<mcap::RunChannel>(channel - run.first_channel);
        return &run_id;
      }
    }
    return nullptr;
  }

  // Subscribes this connection to the run's stream at its rate; false with a status sent.
  bool start_stream(const std::string& run_id, RunState& run) {
    if (run.stream != 0) return true;
    if (streams_.size() >= limits_.max_subscriptions_per_connection) {
      send_error("run " + run_id + ": this connection streams " + std::to_string(streams_.size()) +
                 " runs (max-subscriptions-per-connection " + std::to_string(limits_.max_subscriptions_per_connection) +
                 ")");
      return false;
    }
    const std::uint64_t id = host_.next_subscription_id();
    streams_[id] = run_id;
    v1::SubscribeRequest req;
    req.set_run_id(run_id);
    req.set_max_rate_hz(run.rate_hz);
    try {
      host_.subscribe(req, Encoding::kBinary, id, this->weak_from_this(), nullptr);
    } catch (const RequestError& e) {
      streams_.erase(id);
      send_error("run " + run_id + ": " + e.what());
      return false;
    }
    run.stream = id;
    spdlog::info("connection {} foxglove stream of run {} at {} Hz", id_, run_id, run.rate_hz);
    return true;
  }

  void end_stream(const std::string& run_id, RunState& run) {
    if (run.stream == 0) return;
    host_.unsubscribe(run_id, run.stream);
    streams_.erase(run.stream);
    run.stream = 0;
  }

  void push_message(const Subscription& s, std::uint32_t client_id, std::uint64_t t, const std::string& payload,
                    std::uint32_t seq) {
    queue_.push_frame(s.queue_id, std::make_shared<const std::string>(fox::message_data(client_id, t, payload)), seq);
  }

  // ---- reading ----

  std::uint64_t hard_message_cap() const { return std::uint64_t{limits_.max_message_bytes} * 16; }

  void do_read() {
    if (closing_ || read_paused_) return;
    reading_ = true;
    ws_.async_read_some(buffer_, 64 * 1024,
                        boost::beast::bind_front_handler(&FoxgloveSession::on_read, this->shared_from_this()));
  }

  void on_read(beast_error ec, std::size_t bytes) {
    namespace websocket = boost::beast::websocket;
    reading_ = false;
    if (ec) {
      spdlog::info("connection {} foxglove read ended: {}", id_, ec.message());
      return finish();
    }
    message_bytes_ += bytes;
    if (message_bytes_ > hard_message_cap()) {
      spdlog::info("connection {} closed: a message beyond {} bytes", id_, hard_message_cap());
      metrics_.request_errors_total.fetch_add(1, std::memory_order_relaxed);
      buffer_.clear();
      close_code_ = websocket::close_code::too_big;
      close_text_ = "message beyond " + std::to_string(hard_message_cap()) + " bytes";
      closing_ = true;
      queue_.stop_streams();
      return maybe_write();
    }
    if (message_bytes_ > limits_.max_message_bytes) {
      oversized_ = true;
      buffer_.clear();
    }
    if (ws_.is_message_done()) {
      if (oversized_) {
        metrics_.request_errors_total.fetch_add(1, std::memory_order_relaxed);
        send_error("the message has " + std::to_string(message_bytes_) + " bytes; the limit is " +
                   std::to_string(limits_.max_message_bytes) + " (max-message-bytes)");
      } else {
        const auto data = buffer_.data();
        handle(std::string_view(static_cast<const char*>(data.data()), data.size()), ws_.got_binary());
      }
      buffer_.clear();
      message_bytes_ = 0;
      oversized_ = false;
    }
    if (queue_.control_bytes() > limits_.control_queue_bytes) {
      read_paused_ = true;
      return;
    }
    do_read();
  }

  bool take_request_token() {
    const auto now = std::chrono::steady_clock::now();
    const double elapsed = std::chrono::duration<double>(now - request_refill_).count();
    request_refill_ = now;
    request_tokens_ = std::min(static_cast<double>(limits_.request_burst),
                               request_tokens_ + elapsed * limits_.max_requests_per_s);
    if (request_tokens_ < 1.0) return false;
    request_tokens_ -= 1.0;
    return true;
  }

  void handle(std::string_view data, bool binary) {
    metrics_.requests_total.fetch_add(1, std::memory_order_relaxed);
    if (!take_request_token()) {
      metrics_.requests_rate_limited_total.fetch_add(1, std::memory_order_relaxed);
      return send_error("more than " + std::to_string(limits_.max_requests_per_s) +
                        " requests/s (max-requests-per-s): this message was not carried out; send it again later");
    }
    fox::ClientOp op;
    std::string error;
    if (!(binary ? fox::decode_binary(data, op, error) : fox::decode_text(data, op, error))) {
      metrics_.request_errors_total.fetch_add(1, std::memory_order_relaxed);
      spdlog::info("connection {} foxglove message refused: {}", id_, error);
      return send_error(error);
    }
    try {
      switch (op.kind) {
        case fox::ClientOp::Kind::kSubscribe: subscribe(op); break;
        case fox::ClientOp::Kind::kUnsubscribe: unsubscribe(op); break;
        case fox::ClientOp::Kind::kGetParameters: get_parameters(op); break;
        case fox::ClientOp::Kind::kSetParameters: set_parameters(op); break;
        case fox::ClientOp::Kind::kSubscribeParameterUpdates: subscribe_parameters(op); break;
        case fox::ClientOp::Kind::kUnsubscribeParameterUpdates:
          for (const std::string& n : op.names) watched_params_.erase(n);
          break;
        case fox::ClientOp::Kind::kServiceCall: call_service(op); break;
      }
    } catch (const std::exception& e) {
      spdlog::error("connection {} foxglove message failed: {}", id_, e.what());
      send_error(std::string("the server failed: ") + e.what());
    }
  }

  void subscribe(const fox::ClientOp& op) {
    for (const auto& [client_id, channel] : op.subscriptions) {
      if (subscriptions_.count(client_id) != 0) {
        send_error("subscribe: subscription id " + std::to_string(client_id) + " is already in use on this connection");
        continue;
      }
      mcap::RunChannel kind{};
      const std::string* run_id = run_of_channel(channel, kind);
      if (run_id == nullptr) {
        send_error("subscribe: unknown channel id " + std::to_string(channel) + " (not advertised, or unadvertised)");
        continue;
      }
      RunState& run = runs_.at(*run_id);
      if (!start_stream(*run_id, run)) continue;
      const std::uint64_t queue_id = next_queue_id_++;
      queue_.add_raw_subscription(queue_id, *run_id, run.rate_hz);
      subscriptions_[client_id] = Subscription{*run_id, kind, queue_id};
      watched_run_ = *run_id;
    }
  }

  void unsubscribe(const fox::ClientOp& op) {
    for (const std::uint32_t client_id : op.subscription_ids) {
      auto it = subscriptions_.find(client_id);
      if (it == subscriptions_.end()) {
        send_error("unsubscribe: unknown subscription id " + std::to_string(client_id));
        continue;
      }
      const std::string run_id = it->second.run_id;
      queue_.remove_subscription(it->second.queue_id);
      subscriptions_.erase(it);
      const bool still = std::any_of(subscriptions_.begin(), subscriptions_.end(),
                                     [&](const auto& s) { return s.second.run_id == run_id; });
      if (!still) end_stream(run_id, runs_.at(run_id));
    }
  }

  // ---- parameters ----

  // Reads the current parameters of the runs `names` name (RunInfo.params of getRun: listRuns
  // carries only the changed ones).
  template <class Names>
  void load_params(const Names& names) {
    std::set<std::string> loaded;
    for (const auto& entry : names) {
      std::string run_id, key;
      if (!fox::split_parameter_name(name_of(entry), run_id, key) || !loaded.insert(run_id).second) continue;
      load_run_params(run_id);
    }
  }
  static const std::string& name_of(const std::string& name) { return name; }
  static const std::string& name_of(const fox::Parameter& p) { return p.name; }
  template <class V>
  static const std::string& name_of(const std::pair<const std::string, V>& entry) { return entry.first; }

  void load_run_params(const std::string& run_id) {
    auto it = runs_.find(run_id);
    if (it == runs_.end()) return;
    v1::ClientMessage get;
    get.mutable_get_run()->set_run_id(run_id);
    try {
      std::optional<v1::ServerMessage> reply = host_.handle_request(get, Encoding::kBinary, source());
      if (reply && reply->has_run()) it->second.params = reply->run().run().params();
    } catch (const RequestError&) {
      // removed meanwhile: the next look at the run list unadvertises it
    }
  }

  // The parameter's value (as last loaded), or nullopt when there is no such parameter.
  std::optional<fox::ParameterValue> value_of(const std::string& name) const {
    std::string run_id, key;
    if (!fox::split_parameter_name(name, run_id, key)) return std::nullopt;
    auto it = runs_.find(run_id);
    if (it == runs_.end()) return std::nullopt;
    if (key == "rate") return it->second.rate_hz;
    for (const v1::ParamValue& p : it->second.params) {
      if (p.key() != key) continue;
      if (p.value_case() == v1::ParamValue::kNumber) return p.number();
      return p.text();
    }
    return std::nullopt;
  }

  std::vector<fox::Parameter> all_parameters() const {
    std::vector<fox::Parameter> out;
    for (const auto& [run_id, run] : runs_) {
      const std::string prefix = "/runs/" + run_id + "/";
      out.push_back({prefix + "rate", run.rate_hz});
      for (const v1::ParamValue& p : run.params) {
        if (p.value_case() == v1::ParamValue::kNumber) {
          out.push_back({prefix + p.key(), p.number()});
        } else {
          out.push_back({prefix + p.key(), p.text()});
        }
      }
    }
    return out;
  }

  void get_parameters(const fox::ClientOp& op) {
    if (op.names.empty()) {
      for (const auto& entry : runs_) load_run_params(entry.first);
      return send_text(fox::parameter_values(all_parameters(), op.request_id));
    }
    load_params(op.names);
    std::vector<fox::Parameter> out;
    std::string unknown;
    for (const std::string& name : op.names) {
      if (auto v = value_of(name)) {
        out.push_back({name, std::move(*v)});
      } else {
        unknown += (unknown.empty() ? "" : ", ") + name.substr(0, 200);
      }
    }
    if (!unknown.empty()) {
      send_status(fox::Level::kWarning, "getParameters: no parameter " + unknown + " (names are /runs/{id}/{key})");
    }
    send_text(fox::parameter_values(out, op.request_id));
  }

  void set_parameters(const fox::ClientOp& op) {
    // one SetParams request per run, in the order the runs first appear
    std::vector<std::string> order;
    std::map<std::string, v1::SetParamsRequest> requests;
    std::vector<fox::Parameter> answer;
    for (const fox::Parameter& p : op.parameters) {
      std::string run_id, key;
      if (!fox::split_parameter_name(p.name, run_id, key)) {
        send_error("setParameters: '" + p.name.substr(0, 200) + "' is not a parameter name (/runs/{id}/{key})");
        continue;
      }
      auto run = runs_.find(run_id);
      if (run == runs_.end()) {
        send_error("setParameters " + p.name.substr(0, 200) + ": no run '" + run_id.substr(0, 100) + "'");
        continue;
      }
      answer.push_back({p.name, std::nullopt});
      if (key == "rate") {
        set_rate(run_id, run->second, p);
        continue;
      }
      auto [req, fresh] = requests.try_emplace(run_id);
      if (fresh) {
        order.push_back(run_id);
        req->second.set_run_id(run_id);
      }
      v1::ParamValue& v = *req->second.add_params();
      v.set_key(key);
      if (const double* d = std::get_if<double>(&*p.value)) {
        v.set_number(*d);
      } else {
        v.set_text(std::get<std::string>(*p.value));
      }
    }
    for (const std::string& run_id : order) {
      v1::ClientMessage msg;
      msg.set_request_id("setParameters");
      *msg.mutable_set_params() = requests[run_id];
      try {
        std::optional<v1::ServerMessage> reply = host_.handle_request(msg, Encoding::kBinary, source());
        if (reply && reply->has_params_set()) {
          spdlog::info("connection {} foxglove set {} parameters of run {} from t={}", id_,
                       reply->params_set().params_size(), run_id, reply->params_set().effective_sim_time());
        }
      } catch (const RequestError& e) {
        std::string text = "setParameters of run " + run_id + ": " + e.what();
        if (!e.field.empty()) text += " (" + e.field + ")";
        send_error(text);
      }
    }
    load_params(answer);
    for (fox::Parameter& p : answer) p.value = value_of(p.name);
    send_text(fox::parameter_values(answer, op.request_id));
    send_parameter_updates();
  }

  void set_rate(const std::string& run_id, RunState& run, const fox::Parameter& p) {
    const double* rate = std::get_if<double>(&*p.value);
    if (rate == nullptr || !(*rate > 0.0) || *rate > limits_.max_rate_hz) {
      return send_error("setParameters " + p.name + ": the rate must be a number in (0, " +
                        std::to_string(limits_.max_rate_hz) + "] Hz (max-rate-hz)");
    }
    run.rate_hz = *rate;
    if (run.stream != 0) {
      // a new subscription at the new rate
      end_stream(run_id, run);
      start_stream(run_id, run);
    }
  }

  void subscribe_parameters(const fox::ClientOp& op) {
    load_params(op.names);
    for (const std::string& n : op.names) {
      if (watched_params_.size() >= kMaxWatchedParameters) {
        return send_error("subscribeParameterUpdates: more than " + std::to_string(kMaxWatchedParameters) +
                          " parameters watched on this connection");
      }
      watched_params_[n] = value_of(n);
    }
  }

  void send_parameter_updates() {
    if (watched_params_.empty()) return;
    load_params(watched_params_);
    std::vector<fox::Parameter> changed;
    for (auto& [name, last] : watched_params_) {
      std::optional<fox::ParameterValue> now = value_of(name);
      if (now != last) {
        last = now;
        changed.push_back({name, now});
      }
    }
    if (!changed.empty()) send_text(fox::parameter_values(changed, ""));
  }

  // ---- services ----

  void call_service(const fox::ClientOp& op) {
    if (op.service_id != kCreateRun && op.service_id != kControlRun && op.service_id != kAnalyze) {
      return send_text(fox::service_call_failure(op.service_id, op.call_id,
                                                 "unknown service id " + std::to_string(op.service_id)));
    }
    if (op.encoding != "protobuf") {
      return send_text(fox::service_call_failure(op.service_id, op.call_id,
                                                 "encoding '" + op.encoding.substr(0, 64) + "' is not supported (protobuf)"));
    }
    v1::ClientMessage wrapped;
    wrapped.set_request_id("call-" + std::to_string(op.call_id));
    google::protobuf::Message* body = nullptr;
    switch (op.service_id) {
      case kCreateRun: body = wrapped.mutable_create_run(); break;
      case kControlRun: body = wrapped.mutable_control_run(); break;
      default: body = wrapped.mutable_analyze(); break;
    }
    if (!body->ParseFromString(op.payload)) {
      return send_text(fox::service_call_failure(op.service_id, op.call_id,
                                                 "the request does not parse as " + body->GetDescriptor()->full_name()));
    }
    // the same checks as a binary request on /ws
    v1::ClientMessage msg;
    CodecError err;
    std::string ignored;
    if (!decode_client(wrapped.SerializeAsString(), Encoding::kBinary, msg, err, ignored)) {
      return send_text(fox::service_call_failure(op.service_id, op.call_id, err.code + ": " + err.message +
                                                                             (err.field.empty() ? "" : " (" + err.field + ")")));
    }
    std::optional<v1::ServerMessage> reply;
    try {
      reply = host_.handle_request(msg, Encoding::kBinary, source());
    } catch (const RequestError& e) {
      std::string text = e.code + ": " + e.what();
      if (!e.field.empty()) text += " (" + e.field + ")";
      return send_text(fox::service_call_failure(op.service_id, op.call_id, text));
    }
    if (!reply) {
      pending_calls_[msg.request_id()] = {op.service_id, op.call_id};
      return;
    }
    if (op.service_id == kAnalyze && reply->has_analysis_started()) {
      // answered with its result, when it comes (its progress is not passed on)
      if (pending_analyses_.size() >= kMaxPendingAnalyses) {
        return send_text(fox::service_call_failure(op.service_id, op.call_id,
                                                   "more than " + std::to_string(kMaxPendingAnalyses) +
                                                       " analyses waiting on this connection"));
      }
      pending_analyses_[reply->analysis_started().analysis_id()] = {op.service_id, op.call_id};
      return;
    }
    if (op.service_id == kCreateRun) refresh_runs();  // its channels before its answer
    answer_call(op.service_id, op.call_id, *reply);
  }

  void answer_call(std::uint32_t service, std::uint32_t call_id, const v1::ServerMessage& reply) {
    if (reply.has_error()) {
      return send_text(fox::service_call_failure(service, call_id, reply.error().code() + ": " + reply.error().message()));
    }
    std::string payload;
    if (service == kCreateRun && reply.has_run_created()) payload = reply.run_created().SerializeAsString();
    if (service == kControlRun && reply.has_controlled()) payload = reply.controlled().SerializeAsString();
    if (service == kAnalyze && reply.has_analysis_result()) payload = reply.analysis_result().SerializeAsString();
    send_control(fox::service_call_response(service, call_id, "protobuf", payload), true);
  }

  RequestSource source() { return RequestSource{id_, this->weak_from_this()}; }

  // ---- the single writer (as /ws's) ----

  void send_text(std::string text) { send_control(std::move(text), false); }
  void send_status(fox::Level level, const std::string& message) { send_text(fox::status(level, message)); }
  void send_error(const std::string& message) { send_status(fox::Level::kError, message); }

  void send_control(std::string data, bool binary) {
    queue_.push_control(std::move(data), binary);
    maybe_write();
  }

  void maybe_write() {
    namespace websocket = boost::beast::websocket;
    if (writing_ || finished_) return;
    if (ws_.next_layer().beast_writing()) return;
    if (!ws_.is_open()) return;
    batch_.clear();
    batch_frames_ = 0;
    std::size_t messages = 0;
    std::optional<PeerWindow> looked;
    while (messages < kBatchMessages && batch_.size() < kBatchBytes && take_next(looked)) {
      append_ws_frame(batch_, current_.binary, current_.data);
      batch_frames_ += current_.kind == OutboundQueue::Kind::kFrame ? 1 : 0;
      ++messages;
      current_.data.clear();
    }
    window_credit_ -= std::min(window_credit_, batch_.size());
    if (messages == 0) {
      if (queue_.stream_waiting()) return look_at_window_later();
      if (closing_ && !close_sent_) {
        close_sent_ = true;
        writing_ = true;
        ws_.async_close(websocket::close_reason(close_code_, close_text_),
                        boost::beast::bind_front_handler(&FoxgloveSession::on_close, this->shared_from_this()));
      }
      return;
    }
    writing_ = true;
    ws_.next_layer().write_batch(boost::asio::buffer(batch_),
                                 boost::beast::bind_front_handler(&FoxgloveSession::on_write, this->shared_from_this()));
  }

  void on_write(beast_error ec, std::size_t) {
    writing_ = false;
    if (ec) {
      spdlog::info("connection {} foxglove write failed: {}", id_, ec.message());
      return finish();
    }
    metrics_.ws_writes_total.fetch_add(1, std::memory_order_relaxed);
    metrics_.frames_sent_total.fetch_add(batch_frames_, std::memory_order_relaxed);
    if (read_paused_ && queue_.control_bytes() <= limits_.control_queue_bytes / 2) {
      read_paused_ = false;
      if (!reading_) do_read();
    }
    maybe_write();
  }

  bool take_next(std::optional<PeerWindow>& looked) {
    for (;;) {
      const std::size_t used = batch_.size() + kMaxWsHeaderBytes;
      if (queue_.next(current_, window_credit_ > used ? window_credit_ - used : 0)) return true;
      if (!queue_.stream_waiting() || looked) break;
      looked = peer_window(boost::beast::get_lowest_layer(ws_));
      window_credit_ = looked->room;
      largest_window_ = std::max(largest_window_, looked->window);
    }
    const bool never_fits = queue_.refused_bytes() + kMaxWsHeaderBytes > largest_window_;
    const bool all_open = looked && looked->room > 0 && looked->room >= largest_window_;
    return batch_.empty() && never_fits && all_open && queue_.next(current_);
  }

  void look_at_window_later() {
    if (window_timer_pending_) return;
    window_timer_pending_ = true;
    window_timer_.expires_after(kWindowPoll);
    window_timer_.async_wait([self = this->shared_from_this()](beast_error) {
      self->window_timer_pending_ = false;
      self->maybe_write();
    });
  }

  void on_close(beast_error ec) {
    writing_ = false;
    spdlog::info("connection {} foxglove closed ({}){}", id_, close_text_, ec ? " (" + ec.message() + ")" : "");
    if (!reading_) finish();
  }

  void finish() {
    if (finished_) return;
    finished_ = true;
    window_timer_.cancel();
    poll_timer_.cancel();
    for (auto& [run_id, run] : runs_) end_stream(run_id, run);
    queue_.take_subscriptions();
    host_.connection_closed(id_);
    metrics_.sessions.fetch_sub(1, std::memory_order_relaxed);
    metrics_.connections.fetch_sub(1, std::memory_order_relaxed);
    host_.remove_session(id_);
    close_now(boost::beast::get_lowest_layer(ws_));
  }

  static constexpr double kDefaultRateHz = 30.0;
  static constexpr std::chrono::milliseconds kRunPoll{100};
  static constexpr std::size_t kChannelsPerAdvertise = 50;
  static constexpr std::size_t kMaxWatchedParameters = 1000;
  static constexpr std::size_t kMaxPendingAnalyses = 64;
  static constexpr std::uint64_t kTimeQueue = 0;  // the queue subscription of time messages
  static constexpr std::size_t kBatchMessages = 16;
  static constexpr std::size_t kBatchBytes = 64 * 1024;
  static constexpr int kUnsentBytes = 4 * 1024;
  static constexpr std::size_t kMaxWsHeaderBytes = 10;
  static constexpr std::chrono::milliseconds kWindowPoll{10};

  SessionHost& host_;
  const Limits& limits_;
  Metrics& metrics_;
  const std::uint64_t id_;
  const std::string subprotocol_;
  Mailbox& mailbox_;
  boost::beast::websocket::stream<WriteGate<Stream>> ws_;
  boost::beast::flat_buffer buffer_;
  std::size_t message_bytes_ = 0;
  bool oversized_ = false;
  bool reading_ = false;
  bool read_paused_ = false;
  bool writing_ = false;
  bool closing_ = false;
  bool close_sent_ = false;
  boost::beast::websocket::close_code close_code_ = boost::beast::websocket::close_code::going_away;
  std::string close_text_ = "server shutting down";
  bool finished_ = false;
  OutboundQueue queue_;
  double request_tokens_ = static_cast<double>(limits_.request_burst);
  std::chrono::steady_clock::time_point request_refill_ = std::chrono::steady_clock::now();
  OutboundQueue::Message current_;
  std::string batch_;
  std::uint64_t batch_frames_ = 0;
  std::size_t window_credit_ = 0;
  std::size_t largest_window_ = 0;
  boost::asio::steady_timer window_timer_;
  bool window_timer_pending_ = false;
  boost::asio::steady_timer poll_timer_;

  const Model model_{};  // the scene's torso length (the model's default)
  std::map<std::string, RunState> runs_;
  std::uint32_t next_channel_ = 1;
  std::map<std::uint32_t, Subscription> subscriptions_;  // by the client's subscription id
  std::map<std::uint64_t, std::string> streams_;         // this connection's run streams: id -> run
  std::uint64_t next_queue_id_ = 1;
  std::uint32_t event_seq_ = 0;
  std::string watched_run_;  // the run whose simulated time is the server's time
  std::map<std::string, std::optional<fox::ParameterValue>> watched_params_;
  std::map<std::string, std::pair<std::uint32_t, std::uint32_t>> pending_calls_;  // request id -> service, call
  std::map<std::string, std::pair<std::uint32_t, std::uint32_t>> pending_analyses_;  // analysis id -> service, call
};

/// Takes over an upgraded connection for the Foxglove protocol with the chosen `subprotocol`.
template <class Stream>
void run_foxglove_session(SessionHost& host, std::uint64_t connection, Stream stream, std::string subprotocol,
                          boost::beast::http::request<boost::beast::http::string_body>&& request) {
  auto session = std::make_shared<FoxgloveSession<Stream>>(host, connection, std::move(stream), std::move(subprotocol));
  host.add_session(connection, session);
  session->run(std::move(request));
}

}  // namespace biped::server::net
