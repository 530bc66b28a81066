#pragma once
// The HTTP session: one request at a time, each bounded (header and body size, the whole
// request within the header timeout, the answer's write within a minute plus a second per
// 256 KiB). Serves the probes, /metrics, downloads and the viewer's static files; an upgrade
// on /ws that passes the token and Origin checks is handed to a WebSocket session.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket/rfc6455.hpp>
#include <spdlog/spdlog.h>

#include <condition_variable>
#include <deque>
#include <fstream>
#include <mutex>
#include <iterator>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "biped/server/access.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/static_files.hpp"
#include "net/http_session.hpp"
#include "net/session_host.hpp"
#include "net/stream_ops.hpp"
#include "net/foxglove_session.hpp"
#include "net/ws_session.hpp"

namespace biped::server::net {
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;

inline bool starts_with(std::string_view s, std::string_view p) { return s.substr(0, p.size()) == p; }

template <class Stream>
class HttpSession : public std::enable_shared_from_this<HttpSession<Stream>>, public Closable {
 public:
  HttpSession(SessionHost& host, std::uint64_t id, Stream&& stream, bool foxglove_port)
      : host_(host),
        limits_(host.limits()),
        metrics_(host.metrics()),
        id_(id),
        foxglove_port_(foxglove_port),
        stream_(std::move(stream)) {}

  ~HttpSession() override {
    if (streaming_) streaming_->gone();
    if (!handed_over_) {
      metrics_.connections.fetch_sub(1, std::memory_order_relaxed);
      host_.remove_session(id_);
    }
  }

  void run() {
    boost::asio::dispatch(stream_.get_executor(),
                          beast::bind_front_handler(&HttpSession::do_read, this->shared_from_this()));
  }

  void close_for_shutdown() override {
    boost::asio::post(stream_.get_executor(), [self = this->shared_from_this()] {
      if (!self->busy_) {
        cancel_for_shutdown(self->stream_);
      } else {
        self->close_after_ = true;
        // a download being streamed breaks off: its replay stops at its next piece
        if (self->streaming_) self->streaming_->gone();
      }
    });
  }

 private:
  using Request = http::request<http::string_body>;
  using Response = http::response<http::string_body>;

  void do_read() {
    parser_.emplace();
    parser_->header_limit(limits_.max_http_header_bytes);
    parser_->body_limit(16 * 1024);
    // the whole request (headers and the small body) must arrive within the header timeout:
    // a client sending a byte now and then (slowloris) is cut off
    expire_after(stream_, std::chrono::milliseconds(static_cast<long>(limits_.http_header_timeout_s * 1000)));
    http::async_read(stream_, buffer_, *parser_,
                     beast::bind_front_handler(&HttpSession::on_read, this->shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t) {
    if (ec == http::error::end_of_stream || ec == beast::error::timeout ||
        ec == boost::asio::error::operation_aborted) {
      return do_close();
    }
    if (ec) {
      spdlog::info("connection {} bad HTTP request: {}", id_, ec.message());
      http::status status = http::status::bad_request;
      std::string text = "bad request: " + ec.message();
      if (ec == http::error::header_limit) {
        status = http::status::request_header_fields_too_large;
        text = "the request's headers exceed " + std::to_string(limits_.max_http_header_bytes) +
               " bytes (max-http-header-bytes)";
      } else if (ec == http::error::body_limit) {
        status = http::status::payload_too_large;
        text = "the request's body exceeds 16384 bytes";
      }
      Response res{status, 11};
      res.set(http::field::server, "biped-server");
      res.set(http::field::content_type, "text/plain; charset=utf-8");
      res.body() = text + "\n";
      res.prepare_payload();
      res.keep_alive(false);
      return send(std::move(res));
    }
    Request req = parser_->release();
    metrics_.http_requests_total.fetch_add(1, std::memory_order_relaxed);
    if (websocket::is_upgrade(req)) {
      const std::string_view target(req.target().data(), req.target().size());
      // the Foxglove protocol at /foxglove, and at any path on the --foxglove-port
      const bool foxglove = foxglove_port_ || target == "/foxglove" || starts_with(target, "/foxglove?");
      if (!foxglove && target != "/ws" && !starts_with(target, "/ws?")) {
        return send(text_response(req, http::status::not_found,
                                  "WebSocket is served at /ws (and the Foxglove protocol at /foxglove)\n"));
      }
      if (!authorized(req)) return refuse_unauthorized(req);
      const std::string_view origin = req[http::field::origin];
      if (!host_.origin_allowed(origin, req[http::field::host])) {
        metrics_.requests_refused_total.fetch_add(1, std::memory_order_relaxed);
        spdlog::warn("connection {} WebSocket from origin '{}' refused (allowed-origins)", id_,
                     std::string(origin.substr(0, 200)));
        auto res = text_response(req, http::status::forbidden,
                                 "origin '" + std::string(origin.substr(0, 200)) +
                                     "' may not open a WebSocket here (allowed-origins)\n");
        res.keep_alive(false);
        return send(std::move(res));
      }
      if (foxglove) {
        std::string subprotocol = foxglove_subprotocol(req[http::field::sec_websocket_protocol]);
        if (subprotocol.empty()) {
          auto res = text_response(req, http::status::bad_request,
                                   "the Foxglove WebSocket protocol needs the subprotocol foxglove.websocket.v1 "
                                   "or foxglove.sdk.v1 (Sec-WebSocket-Protocol)\n");
          res.keep_alive(false);
          return send(std::move(res));
        }
        expire_never(stream_);
        handed_over_ = true;
        run_foxglove_session(host_, id_, std::move(stream_), std::move(subprotocol), std::move(req));
        return;
      }
      expire_never(stream_);
      handed_over_ = true;
      run_ws_session(host_, id_, std::move(stream_), std::move(req));
      return;
    }
    route(std::move(req));
  }

  bool authorized(const Request& req) const {
    const std::string_view target(req.target().data(), req.target().size());
    return host_.authorized({req[http::field::authorization], req[http::field::sec_websocket_protocol], target});
  }

  void refuse_unauthorized(const Request& req) {
    metrics_.requests_refused_total.fetch_add(1, std::memory_order_relaxed);
    const std::string_view target(req.target().data(), req.target().size());
    spdlog::warn("connection {} {} {} refused: no valid access token", id_, std::string(req.method_string()),
                 redact_target(target.substr(0, 200)));
    auto res = text_response(req, http::status::unauthorized,
                             "a valid access token is required: send 'Authorization: Bearer <token>', "
                             "offer the WebSocket subprotocol 'bearer.<token>', or add '?token=<token>'\n");
    res.set(http::field::www_authenticate, "Bearer realm=\"biped\"");
    res.keep_alive(false);
    send(std::move(res));
  }

  Response text_response(const Request& req, http::status status, std::string body,
                         const char* type = "text/plain; charset=utf-8") {
    Response res{status, req.version()};
    res.set(http::field::server, "biped-server");
    res.set(http::field::content_type, type);
    res.keep_alive(req.keep_alive());
    res.body() = std::move(body);
    res.prepare_payload();
    return res;
  }

  void route(Request req) {
    const std::string target(req.target().data(), req.target().size());
    const std::string path = target.substr(0, target.find('?'));
    if (req.method() != http::verb::get && req.method() != http::verb::head) {
      auto res = text_response(req, http::status::method_not_allowed, "only GET and HEAD\n");
      res.set(http::field::allow, "GET, HEAD");
      return send(std::move(res));
    }
    if (path == "/healthz") return send(text_response(req, http::status::ok, "ok\n"));
    if (path == "/readyz") {
      const bool ready = host_.ready();
      return send(text_response(req, ready ? http::status::ok : http::status::service_unavailable,
                                ready ? "ready\n" : "not ready\n"));
    }
    // the viewer's files and the probes are open; the API and downloads need the token
    const bool api = path == "/metrics" || starts_with(path, "/runs/");
    if (api && !authorized(req)) return refuse_unauthorized(req);
    if (path == "/metrics") {
      return send(text_response(req, http::status::ok, metrics_.prometheus(), "text/plain; version=0.0.4"));
    }
    if (starts_with(path, "/runs/")) return download(std::move(req), path);
    serve_static(std::move(req));
  }

  void download(Request req, const std::string& path) {
    // /runs/{id}/trajectory.csv, /runs/{id}/summary.json or /runs/{id}/recording.mcap
    const std::string rest = path.substr(6);
    const auto slash = rest.find('/');
    const std::string id = rest.substr(0, slash);
    const std::string what = slash == std::string::npos ? "" : rest.substr(slash + 1);
    DownloadKind kind;
    if (what == "trajectory.csv") {
      kind = DownloadKind::kTrajectoryCsv;
    } else if (what == "summary.json") {
      kind = DownloadKind::kSummaryJson;
    } else if (what == "recording.mcap") {
      kind = DownloadKind::kRecordingMcap;
    } else {
      return send(text_response(req, http::status::not_found,
                                "downloads are /runs/{id}/trajectory.csv, /runs/{id}/summary.json and "
                                "/runs/{id}/recording.mcap\n"));
    }
    busy_ = true;
    auto shared_req = std::make_shared<Request>(std::move(req));
    try {
      host_.download(id, kind, std::make_shared<StreamedDownload>(this->shared_from_this(), shared_req, id));
    } catch (const RequestError& e) {
      busy_ = false;
      send(text_response(*shared_req, http::status::not_found, std::string(e.what()) + "\n"));
    }
  }

  // A download as it is made, handed over from its download thread: a whole answer, or a
  // chunked one piece by piece. The download thread waits while more than kMaxUnsentBytes of
  // its pieces are not yet written, so a slow reader holds the replay back instead of the
  // server's memory filling up.
  static constexpr std::size_t kMaxUnsentBytes = 1024 * 1024;

  class StreamedDownload final : public DownloadSink, public std::enable_shared_from_this<StreamedDownload> {
   public:
    StreamedDownload(std::shared_ptr<HttpSession> session, std::shared_ptr<Request> req, std::string id)
        : session_(std::move(session)), req_(std::move(req)), id_(std::move(id)) {}

    void complete(Download whole) override {
      post([req = req_, id = id_, d = std::move(whole)](HttpSession& s) mutable {
        s.busy_ = false;
        spdlog::info("connection {} download of run {}: {} ({} bytes)", s.id_, id, d.status, d.body.size());
        s.send(s.text_response(*req, static_cast<http::status>(d.status), std::move(d.body), d.content_type.c_str()));
      });
    }
    void begin(std::string content_type) override {
      // the session holds the sink from here until the answer's end
      post([req = req_, type = std::move(content_type), self = this->shared_from_this()](HttpSession& s) {
        s.begin_stream(*req, type, self);
      });
    }
    bool write(std::string piece) override {
      {
        std::unique_lock lock(mu_);
        cv_.wait(lock, [this] { return gone_ || unsent_ < kMaxUnsentBytes; });
        if (gone_) return false;
        unsent_ += piece.size();
      }
      post([p = std::make_shared<std::string>(std::move(piece))](HttpSession& s) mutable {
        s.pending_.push_back(std::move(p));
        s.pump();
      });
      return true;
    }
    void end(bool ok) override {
      post([ok, id = id_](HttpSession& s) {
        s.stream_end_ = ok ? StreamEnd::kComplete : StreamEnd::kBrokenOff;
        spdlog::info("connection {} download of run {}: streamed{}", s.id_, id, ok ? "" : ", broken off");
        s.pump();
      });
    }
    // from the session's strand
    void sent(std::size_t bytes) {
      std::lock_guard lock(mu_);
      unsent_ -= bytes;
      cv_.notify_all();
    }
    void gone() {
      std::lock_guard lock(mu_);
      gone_ = true;
      cv_.notify_all();
    }
   private:
    template <class F>
    void post(F&& f) {
      boost::asio::post(session_->stream_.get_executor(), [s = session_, f = std::forward<F>(f)]() mutable { f(*s); });
    }

    std::shared_ptr<HttpSession> session_;
    std::shared_ptr<Request> req_;
    std::string id_;
    std::mutex mu_;
    std::condition_variable cv_;
    std::size_t unsent_ = 0;
    bool gone_ = false;
  };

  enum class StreamEnd { kNotYet, kComplete, kBrokenOff };

  void begin_stream(const Request& req, const std::string& type, std::shared_ptr<StreamedDownload> sink) {
    streaming_ = std::move(sink);
    stream_end_ = StreamEnd::kNotYet;
    auto head = std::make_shared<http::response<http::empty_body>>(http::status::ok, req.version());
    head->set(http::field::server, "biped-server");
    head->set(http::field::content_type, type);
    head->keep_alive(req.keep_alive());
    head->chunked(true);
    keep_alive_ = req.keep_alive();
    auto sr = std::make_shared<http::response_serializer<http::empty_body>>(*head);
    writing_ = true;
    expire_after(stream_, std::chrono::seconds(60));
    http::async_write_header(stream_, *sr, [self = this->shared_from_this(), head, sr](beast::error_code ec, std::size_t) {
      self->writing_ = false;
      if (ec) return self->stream_failed();
      self->pump();
    });
  }

  // Writes the next piece of a streamed download, or its end, one write at a time.
  void pump() {
    if (writing_ || !streaming_) return;
    if (!pending_.empty()) {
      std::shared_ptr<std::string> piece = std::move(pending_.front());
      pending_.pop_front();
      writing_ = true;
      // a minute, plus a second per 256 KiB, for each piece, as for a whole answer
      expire_after(stream_, std::chrono::seconds(60 + static_cast<long>(piece->size() / (256 * 1024))));
      boost::asio::async_write(stream_, http::make_chunk(boost::asio::buffer(*piece)),
                               [self = this->shared_from_this(), piece](beast::error_code ec, std::size_t) {
                                 self->writing_ = false;
                                 self->streaming_->sent(piece->size());
                                 if (ec) return self->stream_failed();
                                 self->pump();
                               });
      return;
    }
    if (stream_end_ == StreamEnd::kNotYet) return;
    if (stream_end_ == StreamEnd::kBrokenOff) return stream_failed();  // no last chunk: incomplete
    writing_ = true;
    boost::asio::async_write(stream_, http::make_chunk_last(), [self = this->shared_from_this()](beast::error_code ec,
                                                                                               std::size_t) {
      self->writing_ = false;
      auto done = std::move(self->streaming_);
      self->busy_ = false;
      if (ec) {
        done->gone();
        return self->do_close();
      }
      if (!self->keep_alive_ || self->close_after_ || self->host_.shutting_down()) {
        return close_after_answer(self->stream_);
      }
      self->do_read();
    });
  }

  void stream_failed() {
    if (auto s = std::move(streaming_)) s->gone();
    pending_.clear();
    busy_ = false;
    do_close();
  }

  void serve_static(Request req) {
    const std::string_view target(req.target().data(), req.target().size());
    const StaticResult r = resolve_static(host_.web_root(), target);
    if (r.status != 200) {
      spdlog::info("connection {} static {} refused: {} {}", id_, redact_target(target.substr(0, 200)), r.status,
                   r.reason);
      return send(text_response(req, static_cast<http::status>(r.status), r.reason + "\n"));
    }
    std::ifstream in(r.file, std::ios::binary);
    std::string body((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (!in.good() && !in.eof()) {
      return send(text_response(req, http::status::internal_server_error, "cannot read the file\n"));
    }
    auto res = text_response(req, http::status::ok, std::move(body), mime_type(r.file).c_str());
    res.set(http::field::cache_control, "no-cache");
    if (req.method() == http::verb::head) {
      const auto size = res.body().size();
      res.body().clear();
      res.content_length(size);
    }
    send(std::move(res));
  }

  void send(Response&& res) {
    auto sp = std::make_shared<Response>(std::move(res));
    // the request's header timeout (set when its read began) no longer applies: the answer
    // gets a minute, plus a second per 256 KiB of body (a 300 MB download over a slow link),
    // and a reader that stalls longer is cut off
    expire_after(stream_, std::chrono::seconds(60 + static_cast<long>(sp->body().size() / (256 * 1024))));
    http::async_write(stream_, *sp, [self = this->shared_from_this(), sp](beast::error_code ec, std::size_t) {
      if (ec) return self->do_close();
      if (!sp->keep_alive() || self->close_after_ || self->host_.shutting_down()) {
        return close_after_answer(self->stream_);
      }
      self->do_read();
    });
  }

  void do_close() { close_after_send(stream_); }

  SessionHost& host_;
  const Limits& limits_;
  Metrics& metrics_;
  const std::uint64_t id_;
  const bool foxglove_port_;  // every upgrade is to the Foxglove protocol (--foxglove-port)
  Stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
  bool busy_ = false;
  bool close_after_ = false;
  bool handed_over_ = false;
  // a download being streamed: its sink, the pieces waiting, how it ends
  std::shared_ptr<StreamedDownload> streaming_;
  std::deque<std::shared_ptr<std::string>> pending_;
  StreamEnd stream_end_ = StreamEnd::kNotYet;
  bool writing_ = false;
  bool keep_alive_ = true;
};

template <class Stream>
void run_http_session(SessionHost& host, std::uint64_t connection, Stream stream, bool foxglove_port) {
  auto session = std::make_shared<HttpSession<Stream>>(host, connection, std::move(stream), foxglove_port);
  host.add_session(connection, session);
  session->run();
}

}  // namespace biped::server::net
