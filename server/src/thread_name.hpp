#pragma once

#include <pthread.h>

namespace biped::server {

/// Names the calling thread (at most 15 characters) so that top -H, perf and gdb show which of
/// the server's threads is busy: biped-io, biped-worker, biped-pacer, biped-sweep.
inline void name_this_thread(const char* name) { pthread_setname_np(pthread_self(), name); }

}  // namespace biped::server
