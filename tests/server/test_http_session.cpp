// The HTTP session on an in-memory stream, against a fake application: static files from a
// temporary web root, the probes, downloads, and the checks in front of the WebSocket.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <gtest/gtest.h>

#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/http.hpp>

#include <filesystem>
#include <fstream>
#include <random>

#include "fake_session_host.hpp"

namespace biped::test {
namespace {

namespace beast = boost::beast;
namespace http = beast::http;
namespace fs = std::filesystem;

class HttpSessionTest : public ::testing::Test {
 protected:
  HttpSessionTest() {
    dir = fs::temp_directory_path() / ("biped_http_session_" + std::to_string(std::random_device{}()));
    fs::create_directories(dir / "web" / "js");
    std::ofstream(dir / "web" / "index.html") << "<h1>biped</h1>\n";
    std::ofstream(dir / "web" / "js" / "app.js") << "export const x = 1;\n";
    std::ofstream(dir / "secret.txt") << "not for the web\n";
    host.web_root_ = fs::canonical(dir / "web");
  }
  ~HttpSessionTest() override {
    std::error_code ignored;
    fs::remove_all(dir, ignored);
  }

  // one request on a new connection
  http::response<http::string_body> request(http::verb method, const std::string& target,
                                            const std::vector<std::pair<http::field, std::string>>& fields = {}) {
    beast::test::stream server_side(host.ioc);
    auto client = std::make_unique<beast::test::stream>(host.ioc);
    client->connect(server_side);
    host.accept(std::move(server_side));
    http::request<http::string_body> req{method, target, 11};
    req.set(http::field::host, "localhost");
    for (const auto& [field, value] : fields) req.set(field, value);
    bool done = false;
    beast::error_code ec;
    http::async_write(*client, req, [&](beast::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    EXPECT_TRUE(host.run_until([&] { return done; }));
    EXPECT_FALSE(ec) << ec.message();
    http::response<http::string_body> res;
    beast::flat_buffer buffer;
    done = false;
    http::async_read(*client, buffer, res, [&](beast::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    EXPECT_TRUE(host.run_until([&] { return done; }));
    EXPECT_FALSE(ec) << ec.message();
    clients.push_back(std::move(client));  // keep-alive connections stay open to the end
    return res;
  }
  http::response<http::string_body> get(const std::string& target,
                                        const std::vector<std::pair<http::field, std::string>>& fields = {}) {
    return request(http::verb::get, target, fields);
  }

  static std::vector<std::pair<http::field, std::string>> upgrade_fields() {
    return {{http::field::connection, "Upgrade"},
            {http::field::upgrade, "websocket"},
            {http::field::sec_websocket_version, "13"},
            {http::field::sec_websocket_key, "dGhlIHNhbXBsZSBub25jZQ=="}};
  }

  FakeHost host;  // first: its io_context outlives the clients
  std::vector<std::unique_ptr<beast::test::stream>> clients;
  fs::path dir;
};

TEST_F(HttpSessionTest, ServesAStaticFileFromTheWebRoot) {
  auto res = get("/index.html");
  EXPECT_EQ(res.result(), http::status::ok);
  EXPECT_EQ(res.body(), "<h1>biped</h1>\n");
  EXPECT_NE(std::string(res[http::field::content_type]).find("text/html"), std::string::npos);
  EXPECT_EQ(res[http::field::cache_control], "no-cache");

  res = get("/");
  EXPECT_EQ(res.result(), http::status::ok);
  EXPECT_EQ(res.body(), "<h1>biped</h1>\n");

  res = get("/js/app.js");
  EXPECT_EQ(res.result(), http::status::ok);
  EXPECT_NE(std::string(res[http::field::content_type]).find("javascript"), std::string::npos);
}

TEST_F(HttpSessionTest, HeadSendsTheLengthWithoutTheBody) {
  beast::test::stream server_side(host.ioc);
  beast::test::stream client(host.ioc);
  client.connect(server_side);
  host.accept(std::move(server_side));
  http::request<http::empty_body> req{http::verb::head, "/index.html", 11};
  req.set(http::field::host, "localhost");
  bool done = false;
  http::async_write(client, req, [&](beast::error_code, std::size_t) { done = true; });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  http::response_parser<http::empty_body> parser;
  parser.skip(true);  // a HEAD answer has no body whatever its Content-Length says
  beast::flat_buffer buffer;
  done = false;
  http::async_read(client, buffer, parser, [&](beast::error_code, std::size_t) { done = true; });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  EXPECT_EQ(parser.get().result(), http::status::ok);
  EXPECT_EQ(parser.get()[http::field::content_length], "15");
}

TEST_F(HttpSessionTest, AMissingFileIs404) {
  const auto res = get("/missing.html");
  EXPECT_EQ(res.result(), http::status::not_found);
}

TEST_F(HttpSessionTest, NothingOutsideTheWebRootIsServed) {
  for (const std::string target : {"/../secret.txt", "/%2e%2e/secret.txt", "/js/../../secret.txt",
                                   "/..%2fsecret.txt", "/js%5c..%5c..%5csecret.txt"}) {
    SCOPED_TRACE(target);
    const auto res = get(target);
    EXPECT_TRUE(res.result() == http::status::bad_request || res.result() == http::status::forbidden ||
                res.result() == http::status::not_found)
        << res.result_int();
    EXPECT_EQ(res.body().find("not for the web"), std::string::npos);
  }
}

TEST_F(HttpSessionTest, ProbesAndMethods) {
  EXPECT_EQ(get("/healthz").body(), "ok\n");
  EXPECT_EQ(get("/readyz").result(), http::status::ok);
  host.shutting_down_ = true;
  EXPECT_EQ(get("/readyz").result(), http::status::service_unavailable);
  host.shutting_down_ = false;
  const auto res = request(http::verb::post, "/index.html");
  EXPECT_EQ(res.result(), http::status::method_not_allowed);
  EXPECT_EQ(res[http::field::allow], "GET, HEAD");
  EXPECT_EQ(host.metrics_.http_requests_total.load(), 4u);
}

TEST_F(HttpSessionTest, DownloadsGoToTheApplication) {
  auto res = get("/runs/r1/trajectory.csv");
  EXPECT_EQ(res.result(), http::status::ok);
  EXPECT_EQ(res.body(), "t,x\n0,1\n");
  EXPECT_EQ(res[http::field::content_type], "text/csv");
  EXPECT_EQ(get("/runs/r9/trajectory.csv").result(), http::status::not_found);
  EXPECT_EQ(get("/runs/r1/other.bin").result(), http::status::not_found);
}

TEST_F(HttpSessionTest, AStreamedDownloadArrivesWholeInChunks) {
  auto res = get("/runs/r2/trajectory.csv");
  EXPECT_EQ(res.result(), http::status::ok);
  EXPECT_TRUE(res.chunked());
  EXPECT_EQ(res.body(), "t,x\n0,1\n1,2\n");
  EXPECT_EQ(res[http::field::content_type], "text/csv");
  // the connection stays usable after the last chunk
  EXPECT_EQ(get("/runs/r1/trajectory.csv").body(), "t,x\n0,1\n");
}

TEST_F(HttpSessionTest, AStreamedDownloadThatBreaksOffIsNeverComplete) {
  beast::test::stream server_side(host.ioc);
  auto client = std::make_unique<beast::test::stream>(host.ioc);
  client->connect(server_side);
  host.accept(std::move(server_side));
  http::request<http::string_body> req{http::verb::get, "/runs/r3/trajectory.csv", 11};
  req.set(http::field::host, "localhost");
  bool done = false;
  beast::error_code ec;
  http::async_write(*client, req, [&](beast::error_code e, std::size_t) {
    ec = e;
    done = true;
  });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  http::response_parser<http::string_body> parser;
  beast::flat_buffer buffer;
  done = false;
  http::async_read(*client, buffer, parser, [&](beast::error_code e, std::size_t) {
    ec = e;
    done = true;
  });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  EXPECT_TRUE(ec) << "a body cut short must not read as a whole answer";
  EXPECT_FALSE(parser.is_done());
  EXPECT_EQ(parser.get().result(), http::status::ok);
}

TEST_F(HttpSessionTest, TheTokenGuardsTheApiButNotTheViewer) {
  host.token = "sesame";
  EXPECT_EQ(get("/index.html").result(), http::status::ok);
  EXPECT_EQ(get("/metrics").result(), http::status::unauthorized);
  EXPECT_EQ(get("/metrics", {{http::field::authorization, "Bearer sesame"}}).result(), http::status::ok);
  EXPECT_EQ(get("/runs/r1/trajectory.csv?token=sesame").result(), http::status::ok);

  auto fields = upgrade_fields();
  const auto refused = get("/ws", fields);
  EXPECT_EQ(refused.result(), http::status::unauthorized);
  EXPECT_EQ(refused[http::field::www_authenticate], "Bearer realm=\"biped\"");
  EXPECT_EQ(host.metrics_.requests_refused_total.load(), 2u);
}

TEST_F(HttpSessionTest, AWebSocketFromAForeignOriginIsRefused) {
  auto fields = upgrade_fields();
  fields.emplace_back(http::field::origin, "https://elsewhere.example");
  const auto res = get("/ws", fields);
  EXPECT_EQ(res.result(), http::status::forbidden);
  EXPECT_NE(res.body().find("elsewhere.example"), std::string::npos);
  EXPECT_EQ(get("/other", upgrade_fields()).result(), http::status::not_found);
}

TEST_F(HttpSessionTest, ABrokenRequestIs400AndEveryConnectionIsGivenBack) {
  beast::test::stream server_side(host.ioc);
  beast::test::stream client(host.ioc);
  client.connect(server_side);
  host.accept(std::move(server_side));
  const std::string garbage = "NOT HTTP AT ALL\r\n\r\n";
  bool done = false;
  boost::asio::async_write(client, boost::asio::buffer(garbage), [&](beast::error_code, std::size_t) { done = true; });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  http::response<http::string_body> res;
  beast::flat_buffer buffer;
  done = false;
  http::async_read(client, buffer, res, [&](beast::error_code, std::size_t) { done = true; });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  EXPECT_EQ(res.result(), http::status::bad_request);
  EXPECT_FALSE(res.keep_alive());

  get("/index.html");
  for (auto& c : clients) c->close();
  client.close();
  EXPECT_TRUE(host.run_until([&] { return host.no_sessions(); }));
  EXPECT_EQ(host.metrics_.connections.load(), 0);
}

}  // namespace
}  // namespace biped::test
