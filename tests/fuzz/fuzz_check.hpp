#pragma once
// A property every fuzz input must keep; a violation prints what and where and aborts, which
// libFuzzer reports as a crash with the input saved.

#include <cstdio>
#include <cstdlib>

#define FUZZ_CHECK(condition, what)                                                    \
  do {                                                                                 \
    if (!(condition)) {                                                                \
      std::fprintf(stderr, "%s:%d: property violated: %s (%s)\n", __FILE__, __LINE__, \
                   what, #condition);                                                  \
      std::abort();                                                                    \
    }                                                                                  \
  } while (false)
