#!/usr/bin/env bash
# Builds the libFuzzer targets in build-fuzz (clang, the libraries instrumented for coverage
# and checked by AddressSanitizer and UBSan) and runs each for SECONDS (default 30) on a
# scratch copy of its seed corpus in tests/fuzz/corpus/<target>/. One line per target; on a
# finding, the target's log tail and the crash file, and a non-zero exit.
#   tests/fuzz/run.sh [SECONDS]
#   BIPED_FUZZ_TARGETS="codec_json params" tests/fuzz/run.sh 600   # some targets, longer
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds=${1:-30}
jobs=${BIPED_JOBS:-2}
read -ra targets <<<"${BIPED_FUZZ_TARGETS:-codec_json codec_binary foxglove params model_json static_path}"
build="build-fuzz"
start=$SECONDS

log=$build/fuzz-build.log
mkdir -p "$build"
if ! { CC=clang CXX=clang++ cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
         -DBIPED_FUZZ=ON -DBIPED_WERROR=ON -DBIPED_SANITIZE=fuzzer-no-link,address,undefined \
         -DBIPED_BUILD_TESTS=OFF -DBIPED_BUILD_BENCH=OFF &&
       cmake --build "$build" -j"$jobs" --target biped_fuzz; } >"$log" 2>&1; then
  tail -n 40 "$log"
  echo "fuzz: the build failed (full log: $log)"
  exit 1
fi
echo "fuzz: built the targets in $((SECONDS - start)) s; $seconds s each"

scratch=$(mktemp -d "${TMPDIR:-/tmp}/biped-fuzz.XXXXXX")
failed=()
for t in "${targets[@]}"; do
  work=$scratch/$t
  mkdir -p "$work/corpus" "$work/findings"
  cp -R "tests/fuzz/corpus/$t/." "$work/corpus/"
  seeds=$(find "$work/corpus" -type f | wc -l)
  rc=0
  ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1} \
  UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1} \
    "$build/tests/fuzz/fuzz_$t" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
      -print_final_stats=1 -artifact_prefix="$work/findings/" "$work/corpus" \
      >"$work/log" 2>&1 || rc=$?
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$work/log" | tail -n 1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$work/log" | tail -n 1)
  cov=$(sed -n 's/.* cov: \([0-9]*\) .*/\1/p' "$work/log" | tail -n 1)
  corpus=$(find "$work/corpus" -type f | wc -l)
  finding=$(find "$work/findings" -type f | head -n 1)
  if [ "$rc" -ne 0 ] || [ -n "$finding" ]; then
    echo "--- fuzz_$t: last lines of $work/log"
    tail -n 40 "$work/log"
    echo "FAIL fuzz_$t: exit $rc, crash file ${finding:-none} (log $work/log)"
    failed+=("fuzz_$t")
    continue
  fi
  printf 'fuzz_%-13s %9s runs %7s exec/s  corpus %4s inputs (%s seeds)  cov %s\n' \
    "$t" "${runs:-?}" "${rate:-?}" "$corpus" "$seeds" "${cov:-?}"
done

if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzz: findings in ${failed[*]}; inputs and logs kept in $scratch"
  exit 1
fi
rm -rf "$scratch"
echo "fuzz: no findings ($((SECONDS - start)) s in all)"
