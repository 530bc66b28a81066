#!/usr/bin/env bash
# scripts/run on a machine without Node.js: its vendor step must fail loudly, before anything is
# built or served, rather than serve a viewer without uPlot. Run on a copy of the scripts and of
# web/'s package files (no node_modules, no vendor/), with PATH holding none of node, npm or
# cmake, and scripts/install-deps replaced by a stub (it would install node and npm).
#   tests/scripts/vendor_without_node.sh SOURCE_DIR
set -euo pipefail
src=$(cd "${1:?usage: vendor_without_node.sh SOURCE_DIR}" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$tmp/tree/scripts" "$tmp/tree/web/tools" "$tmp/bin"
cp "$src/scripts/run" "$src/scripts/vendor-viewer" "$tmp/tree/scripts/"
cp "$src/web/package.json" "$src/web/package-lock.json" "$tmp/tree/web/"
cp "$src/web/tools/vendor.mjs" "$tmp/tree/web/tools/"
printf '#!/bin/bash\necho "install-deps stub: $*"\n' > "$tmp/tree/scripts/install-deps"
chmod +x "$tmp/tree/scripts/"*
# the few commands the scripts need, and nothing else
for cmd in bash env dirname; do ln -s "$(command -v "$cmd")" "$tmp/bin/$cmd"; done
failures=0
check() {  # name, command...
  local name=$1; shift
  local rc=0
  (cd "$tmp" && PATH="$tmp/bin" "$@" >"$tmp/out" 2>"$tmp/err") || rc=$?
  local err; err=$(cat "$tmp/err")
  echo "--- $name: exit $rc"
  sed 's/^/    /' "$tmp/err"
  local ok=1
  [ "$rc" -ne 0 ] || { echo "    FAIL: exit status 0"; ok=0; }
  grep -q "node is not installed" <<<"$err" || { echo "    FAIL: no 'node is not installed'"; ok=0; }
  grep -q "web/vendor/uPlot.esm.js is missing, so the viewer could not draw its plots" <<<"$err" || { echo "    FAIL: the missing file not named"; ok=0; }
  grep -q "scripts/install-deps build installs them" <<<"$err" || { echo "    FAIL: no way to install node said"; ok=0; }
  if grep -qi "cmake\|biped-server:" "$tmp/out" "$tmp/err"; then echo "    FAIL: it went on to build or serve"; ok=0; fi
  [ -e "$tmp/tree/web/vendor/uPlot.esm.js" ] && { echo "    FAIL: a vendor file appeared"; ok=0; }
  [ "$ok" = 1 ] && echo "    ok" || failures=$((failures + 1))
}
check "scripts/vendor-viewer without node" "$tmp/tree/scripts/vendor-viewer"
check "scripts/run without node" "$tmp/tree/scripts/run"
grep -q "install-deps stub: build" "$tmp/out" || { echo "FAIL: scripts/run did not run install-deps build first"; failures=$((failures + 1)); }
[ "$failures" -eq 0 ] || { echo "$failures check(s) failed"; exit 1; }
echo "scripts/run without Node.js fails loudly before building"
