#pragma once

#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cerrno>

namespace biped::server {

/// Puts the calling thread below live runs: Linux's SCHED_IDLE class, where any other thread
/// that wakes on its core preempts it at once, or, where that is refused, `nice` more niceness
/// (Linux applies it to this thread only). For the threads whose work may take seconds of CPU for one
/// request: sweep points and download replays.
inline void lower_this_threads_priority(const char* what, int nice) {
  sched_param param{};
  if (pthread_setschedparam(pthread_self(), SCHED_IDLE, &param) == 0) return;
  const auto tid = static_cast<id_t>(gettid());
  errno = 0;
  const int now = getpriority(PRIO_PROCESS, tid);
  if (errno != 0 || setpriority(PRIO_PROCESS, tid, std::min(now + nice, 19)) != 0) {
    spdlog::warn("{} thread: cannot lower its priority; it competes with live runs", what);
  }
}

}  // namespace biped::server
