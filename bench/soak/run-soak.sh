#!/usr/bin/env bash
# Starts biped-server from BUILD on a free loopback port and soaks it (bench/soak/soak.py).
#   bench/soak/run-soak.sh BUILD [--duration S] [--warmup S] [--connections N] [--report FILE]
# Exit status: soak.py's (0 when RSS, descriptors and errors stay within bounds), or 1 when the
# server did not start or did not exit cleanly on SIGTERM at the end.
set -euo pipefail
build=${1:?usage: run-soak.sh BUILD [soak.py options]}
shift
here=$(cd "$(dirname "$0")" && pwd)
work=$(mktemp -d)
trap 'kill "$server_pid" 2>/dev/null || true; rm -rf "$work"' EXIT
"$build/server/biped-server" --port 0 --port-file "$work/port" --web-root "$here/../../web" \
  --log-level warn --run-retention 5 --demo-run true --max-connections 1000 \
  --max-runs-per-connection 4 --orphan-grace-s 2 > "$work/server.log" 2>&1 &
server_pid=$!
for _ in $(seq 1 100); do [ -s "$work/port" ] && break; sleep 0.05; done
[ -s "$work/port" ] || { cat "$work/server.log"; echo "run-soak.sh: biped-server did not start" >&2; exit 1; }
BIPED_PROTO_PY="$build/clients/python-gen" \
  /usr/bin/python3 "$here/soak.py" --url "ws://127.0.0.1:$(cat "$work/port")/ws" --pid "$server_pid" "$@" || status=$?
status=${status:-0}
kill -TERM "$server_pid"
if ! timeout 20 tail --pid="$server_pid" -f /dev/null; then
  echo "run-soak.sh: biped-server did not exit within 20 s of SIGTERM" >&2; status=1
fi
wait "$server_pid" || { echo "run-soak.sh: biped-server exited with status $? after SIGTERM" >&2; status=1; }
# errors in the server's log other than the provoked ones
grep -E "\] (error|critical)|^[0-9T:.-]+ (error|critical) " "$work/server.log" && { echo "run-soak.sh: errors in the server's log" >&2; status=1; }
exit "$status"
