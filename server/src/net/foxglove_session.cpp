// The Foxglove WebSocket session on TCP, compiled once here.
#include "net/foxglove_session_impl.hpp"

#include <cmath>

#include "biped/server/access.hpp"
#include "net/foxglove_session.hpp"

namespace biped::server::net {

std::string foxglove_subprotocol(std::string_view offered) {
  for (const std::string_view p : offered_subprotocols(offered)) {
    if (p == fox::kSubprotocol || p == fox::kSubprotocolSdk) return std::string(p);
  }
  return {};
}

biped::Frame core_frame(const v1::Frame& f) {
  biped::Frame out;
  auto vec = [](const v1::Vec2& v) { return Vec2(v.x(), v.z()); };
  out.t = f.sim_time();
  out.cm = vec(f.cm());
  out.cm_velocity = vec(f.cm_velocity());
  out.hip = vec(f.hip());
  out.pitch = f.pitch();
  for (int leg = 0; leg < 2; ++leg) {
    out.leg_angle[leg] = leg < f.leg_angle_size() ? f.leg_angle(leg) : 0.0;
    out.leg_length[leg] = leg < f.leg_length_size() ? f.leg_length(leg) : 0.0;
    // angle from the downward vertical, positive ahead of the hip
    out.foot[leg] = out.hip + out.leg_length[leg] * Vec2(std::sin(out.leg_angle[leg]), -std::cos(out.leg_angle[leg]));
  }
  out.phase = f.phase() == v1::PHASE_STANCE ? Phase::kStance : Phase::kFlight;
  out.stance_leg = f.stance_leg() == 0 || f.stance_leg() == 1 ? f.stance_leg() : -1;
  if (out.stance_leg >= 0) out.foot[out.stance_leg] = vec(f.stance_foot());
  if (f.knee_size() == 2) {  // a model with knees: each leg drawn through its knee
    out.has_knees = true;
    for (int leg = 0; leg < 2; ++leg) out.knee[leg] = vec(f.knee(leg));
  }
  out.grf = vec(f.grf());
  out.eri = f.eri();
  out.steps = static_cast<int>(f.steps());
  out.slide = f.slide();
  return out;
}

template void run_foxglove_session<boost::beast::tcp_stream>(SessionHost&, std::uint64_t, boost::beast::tcp_stream, std::string,
    boost::beast::http::request<boost::beast::http::string_body>&&);

}  // namespace biped::server::net
