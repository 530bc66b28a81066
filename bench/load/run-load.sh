#!/usr/bin/env bash
# Starts biped-server on a free port, runs biped-load against it, stops the server with SIGTERM
# and checks it exits 0. Usage: bench/load/run-load.sh BUILD_DIR [biped-load flags...]
#   e.g. bench/load/run-load.sh build --connections 1000 --rate 30 --duration 20
set -euo pipefail
build=${1:?usage: run-load.sh BUILD_DIR [biped-load flags...]}
shift
port_file=$(mktemp)
rm -f "$port_file"
"$build/server/biped-server" --port 0 --port-file "$port_file" --log-level warn --demo-run false \
  ${BIPED_SERVER_FLAGS:-} &
server=$!
for _ in $(seq 100); do [ -s "$port_file" ] && break; sleep 0.05; done
port=$(cat "$port_file")
rm -f "$port_file"
status=0
"$build/bench/load/biped-load" --port "$port" "$@" || status=$?
kill -TERM "$server"
wait "$server" || { echo "biped-server exited with $?" >&2; status=1; }
exit $status
