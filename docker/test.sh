#!/usr/bin/env bash
# Builds the container image with podman and checks it as a user would:
#   - lints docker/Dockerfile (npm dockerfile-utils, offline once installed)
#   - makes a local Debian base with debootstrap (no registry is needed), cached between runs in
#     ${BIPED_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/biped} (BIPED_REFRESH_BASE=1 makes it anew)
#   - builds the image: from source (its build stage compiles with warnings as errors and runs the
#     core tests), or with BIPED_PREBUILT=BUILD_DIR from the programs already built there (a
#     Release build on this Debian 12: `cmake --install BUILD_DIR --strip` into docker/prebuilt/,
#     passed as the Dockerfile's PREBUILT; scripts/test passes build-test, where every test has
#     run). Then the from-source build stage is checked without running it
#     (docker/source_stage.py: its sources configure alone, its targets and packages exist).
#   - checks that every library the programs link resolves in the image
#   - starts it with --network=host on a free port, as the Deployment runs it (non-root, read-only
#     root filesystem, no capabilities), and waits for the image's own HEALTHCHECK
#   - checks /healthz, /readyz, /metrics, the viewer page and its vendored uPlot
#   - drives a run over WebSocket with bipedctl from outside the container and downloads its CSV
#     and summary; asks the image's own bipedctl too
#   - renders docker/k8s with kubectl kustomize, checks the facts that matter in the manifests
#     (docker/k8s_facts.py), GETs the probes' paths on the running server, and runs the sweep
#     Job's pods (every index, the manifest's own command) and the gather Job in the image, then
#     compares the gathered table with an unsharded biped-sim sweep
#   - parses docker/compose.yaml with podman-compose (a dry run)
#   - sends SIGTERM with a client connected: the client is closed with 1001, the server exits 0
#     within its shutdown timeout
# Installs podman, buildah, runc, debootstrap and podman-compose with apt-get when missing (as
# root, or with sudo). BIPED_JOBS (default 2) sets the image build's compile jobs. BIPEDCTL names
# the host's bipedctl (default: build-test/ or build/ of this checkout, else the image's own
# binary copied out and run on the host).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
t_start=$(date +%s)
say() { echo "=== docker/test.sh: $*"; }
die() { echo "docker/test.sh: FAIL: $*" >&2; exit 1; }

sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"
apt_install() {  # packages...: installs those that are missing
  local missing=() p
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  say "installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}
apt_install podman buildah runc debootstrap podman-compose uidmap curl ca-certificates python3
command -v npm >/dev/null || apt_install nodejs npm

# programs already built (BIPED_PREBUILT): a Release build without sanitizers, on the Debian 12
# the image is based on, so that it links the runtime stage's libraries
prebuilt=${BIPED_PREBUILT:-}
if [ -n "$prebuilt" ]; then
  [ -f "$prebuilt/CMakeCache.txt" ] || die "BIPED_PREBUILT=$prebuilt is not a CMake build folder"
  cache_value() { sed -n "s/^$1:[A-Z]*=//p" "$prebuilt/CMakeCache.txt"; }
  [ "$(cache_value CMAKE_BUILD_TYPE)" = Release ] ||
    die "BIPED_PREBUILT=$prebuilt is a '$(cache_value CMAKE_BUILD_TYPE)' build; the image takes Release programs"
  [ -z "$(cache_value BIPED_SANITIZE)" ] ||
    die "BIPED_PREBUILT=$prebuilt is built with sanitizers ($(cache_value BIPED_SANITIZE)); the image has no sanitizer runtimes"
  os=$(. /etc/os-release && echo "${ID:-?} ${VERSION_ID:-?}")
  [ "$os" = "debian 12" ] ||
    die "BIPED_PREBUILT needs programs built on Debian 12, the image's base; this machine is $os (unset it to build from source)"
fi

work=$(mktemp -d /tmp/biped-docker-test.XXXXXX)
ctr="biped-test-$$"
client_pid=""
stage=""
cleanup() {
  local rc=$?
  [ -n "$client_pid" ] && kill "$client_pid" 2>/dev/null || true
  podman rm -f -t 0 "$ctr" >/dev/null 2>&1 || true
  [ -n "$stage" ] && rm -rf "$stage"
  rm -rf "$work"
  exit $rc
}
trap cleanup EXIT INT TERM

# podman here: runc (not crun), explicit ulimits; kubectl never reaches a real cluster
cat > "$work/containers.conf" <<'EOF'
[containers]
default_ulimits = ["nofile=20000:20000","nproc=20000:20000"]
[engine]
runtime = "runc"
EOF
export CONTAINERS_CONF="$work/containers.conf"
: > "$work/kubeconfig"
export KUBECONFIG="$work/kubeconfig"

cache=${BIPED_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/biped}
mkdir -p "$cache"
image=localhost/biped-server:test
base=localhost/biped-base:bookworm

# ---- lint the Dockerfile
lint="$cache/npm/node_modules/.bin/dockerfile-utils"
if [ ! -x "$lint" ]; then
  say "installing dockerfile-utils into $cache/npm"
  npm install --no-audit --no-fund --silent --prefix "$cache/npm" dockerfile-utils@0.16.3 >/dev/null
fi
lint_out=$("$lint" lint docker/Dockerfile 2>&1) || die "dockerfile-utils lint:
$lint_out"
[ -z "$lint_out" ] || die "dockerfile-utils lint reports:
$lint_out"
say "Dockerfile: dockerfile-utils lint clean"

# ---- programs already built: staged in the build context, and the from-source stage checked
# without running it (the image build below does not compile)
build_args=(--build-arg BASE_IMAGE="$base" --build-arg BUILD_JOBS="${BIPED_JOBS:-2}")
ignorefile=docker/Dockerfile.dockerignore
if [ -n "$prebuilt" ]; then
  # up to date with this checkout (nothing to do after scripts/test's build)
  cmake --build "$prebuilt" -j"${BIPED_JOBS:-2}" --target biped-server biped-sim bipedctl >"$work/prebuilt-build.log" 2>&1 ||
    { tail -40 "$work/prebuilt-build.log"; die "cmake --build $prebuilt failed"; }
  stage=$(mktemp -d "$repo/docker/prebuilt/tree.XXXXXX")
  chmod 0755 "$stage"
  cmake --install "$prebuilt" --prefix "$stage" --strip >"$work/install.log" 2>&1 ||
    { cat "$work/install.log"; die "cmake --install $prebuilt failed"; }
  stage_rel=${stage#"$repo/"}
  # the ignore file leaves docker/prebuilt/ out of the context: let this tree in
  { cat docker/Dockerfile.dockerignore; echo "!$stage_rel"; } > "$work/dockerignore"
  ignorefile=$work/dockerignore
  build_args+=(--build-arg PREBUILT="$stage_rel")
  say "programs from $prebuilt: $(cd "$stage" && find . -type f | sed 's|^\./||' | sort | tr '\n' ' ')($(du -sm "$stage" | cut -f1) MB, stripped) in $stage_rel"
  /usr/bin/python3 docker/source_stage.py docker/Dockerfile "$work/source-stage" ||
    die "the Dockerfile's from-source build stage would fail (above)"
fi

# ---- local Debian base: debootstrap minbase, trimmed like the slim images, cached as a tarball
base_tar="$cache/debian-bookworm-minbase.tar"
(
  flock 9
  if [ ! -s "$base_tar" ] || [ "${BIPED_REFRESH_BASE:-0}" = 1 ]; then
    root="$cache/bookworm-rootfs"
    if [ ! -f "$root/.debootstrap-complete" ]; then
      rm -rf "$root"
      say "debootstrap --variant=minbase bookworm into $root (about a minute or two)"
      $sudo debootstrap --variant=minbase bookworm "$root" http://deb.debian.org/debian >"$work/debootstrap.log" 2>&1 ||
        { tail -20 "$work/debootstrap.log"; die "debootstrap failed"; }
      $sudo touch "$root/.debootstrap-complete"
    fi
    # what Debian's slim images leave out, for these and for later installs
    $sudo tee "$root/etc/dpkg/dpkg.cfg.d/slim" >/dev/null <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/groff/*
path-exclude /usr/share/info/*
path-exclude /usr/share/lintian/*
path-exclude /usr/share/linda/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
EOF
    $sudo tee "$root/etc/apt/apt.conf.d/docker-clean" >/dev/null <<'EOF'
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
APT::Update::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
Dir::Cache::pkgcache "";
Dir::Cache::srcpkgcache "";
EOF
    $sudo find "$root/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
    $sudo rm -rf "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/var/cache/apt/* \
      "$root"/var/lib/apt/lists/* "$root"/var/log/*.log "$root"/var/log/apt/* "$root"/tmp/*
    $sudo find "$root/usr/share/locale" -mindepth 1 -maxdepth 1 -not -name locale.alias -exec rm -rf {} +
    $sudo rm -f "$root/.debootstrap-complete"
    $sudo tar -C "$root" --numeric-owner -cf "$base_tar.tmp" .
    mv "$base_tar.tmp" "$base_tar"
    $sudo rm -rf "$root"
    podman rmi -f "$base" >/dev/null 2>&1 || true
  fi
  if ! podman image exists "$base"; then
    podman import --quiet "$base_tar" "$base" >/dev/null
  fi
) 9>"$cache/.lock"
say "base image $base from $base_tar ($(du -m "$base_tar" | cut -f1) MB)"

# ---- build
# npm in the viewer stage trusts what this machine trusts (a TLS-intercepting proxy's CA)
ca_secret=()
[ -s /etc/ssl/certs/ca-certificates.crt ] &&
  ca_secret=(--secret id=ca-certificates,src=/etc/ssl/certs/ca-certificates.crt)
t_build=$(date +%s)
if [ -n "$prebuilt" ]; then
  say "podman build (BASE_IMAGE=$base, PREBUILT=$stage_rel: no toolchain, no compile)"
else
  say "podman build (BASE_IMAGE=$base, from source, -j${BIPED_JOBS:-2})"
fi
podman build --network=host --pull=never --format docker "${build_args[@]}" \
  "${ca_secret[@]}" --ignorefile "$ignorefile" -f docker/Dockerfile -t "$image" . \
  >"$work/build.log" 2>&1 ||
  { tail -40 "$work/build.log"; die "podman build failed (log above)"; }
grep -E "tests passed|tests failed" "$work/build.log" || true
build_s=$(( $(date +%s) - t_build ))
size_bytes=$(podman image inspect --format '{{.Size}}' "$image")
size_mb=$(( size_bytes / 1000000 ))
user=$(podman image inspect --format '{{.Config.User}}' "$image")
say "image $image: ${size_mb} MB, user $user, built in ${build_s} s"
[ "$size_mb" -lt 150 ] || echo "docker/test.sh: note: the image is ${size_mb} MB, above the 150 MB aim"
[[ $user =~ ^[1-9][0-9]*:[0-9]+$ ]] || die "the image's user is '$user', expected a non-root UID:GID"
grep -q '"BIPED_BIND=0.0.0.0"' <<<"$(podman image inspect --format '{{json .Config.Env}}' "$image")" ||
  die "the image does not set BIPED_BIND=0.0.0.0"
grep -q biped-healthcheck <<<"$(podman image inspect --format '{{json .Config.Healthcheck}}' "$image")" ||
  die "the image has no HEALTHCHECK"
# every library the three programs link is in the image (the runtime stage's packages)
podman run --rm --network=none --no-healthcheck "$image" \
  ldd /usr/local/bin/biped-server /usr/local/bin/biped-sim /usr/local/bin/bipedctl > "$work/ldd.txt" ||
  { cat "$work/ldd.txt"; die "ldd failed in the image"; }
! grep -q "not found" "$work/ldd.txt" ||
  { grep "not found" "$work/ldd.txt"; die "the image lacks libraries its programs link (above)"; }
say "libraries: every one the programs link resolves in the image: $(awk '$2 == "=>" {print $1}' "$work/ldd.txt" | sort -u | tr '\n' ' ')"

# ---- run it as the Deployment does, on a free port of the host network
port=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
shutdown_timeout=5
# (podman's complaint that it cannot start systemd timers for the health check is kept out of
# the output: the check is run on demand below)
podman run -d --name "$ctr" --network=host --read-only --tmpfs /tmp --cap-drop=ALL \
  --security-opt=no-new-privileges -e BIPED_PORT="$port" -e BIPED_SHUTDOWN_TIMEOUT="$shutdown_timeout" \
  "$image" >/dev/null 2>"$work/run.err" || { cat "$work/run.err"; die "podman run failed"; }
say "container $ctr on port $port"
healthy=""
for _ in $(seq 1 60); do
  [ "$(podman inspect --format '{{.State.Running}}' "$ctr")" = true ] ||
    { podman logs "$ctr" || true; die "the container stopped"; }
  # podman runs the image's HEALTHCHECK on demand (no systemd timers here)
  if podman healthcheck run "$ctr" >/dev/null 2>&1; then healthy=1; break; fi
  sleep 0.5
done
[ -n "$healthy" ] || { podman logs "$ctr" || true; die "the image's HEALTHCHECK never passed"; }
say "HEALTHCHECK passed ($(podman inspect --format '{{.State.Healthcheck.Status}}' "$ctr" 2>/dev/null || echo healthy))"

url="http://127.0.0.1:$port"
expect_get() {  # path, text the body must contain
  local body
  body=$(curl -fsS --max-time 5 "$url$1") || die "GET $1 failed"
  grep -q -- "$2" <<<"$body" || die "GET $1: no '$2' in the reply"
  echo "  ok: GET $1 -> 200, has '$2'"
}
expect_get /healthz ok
expect_get /readyz ready
expect_get /metrics "# TYPE"
expect_get / "<html"
expect_get /vendor/uPlot.esm.js "uPlot"
expect_get /vendor/uPlot.min.css ".uplot"
curl -fsS --max-time 5 "$url/" | grep -oE 'src="[^"]+\.js"' | sed 's/src="//; s/"$//' | while read -r js; do
  curl -fsS --max-time 5 -o /dev/null "$url/${js#/}" || die "the viewer's script $js is not served"
  echo "  ok: the viewer's script $js is served"
done

# the server process and an exec both run as the image's user
proc_uid=$(podman exec "$ctr" awk '/^Uid:/ {print $2}' /proc/1/status)
exec_uid=$(podman exec "$ctr" id -u)
[ "$proc_uid" = "${user%%:*}" ] && [ "$exec_uid" = "${user%%:*}" ] ||
  die "the server runs as uid $proc_uid (exec: $exec_uid), expected ${user%%:*}"
say "non-root: biped-server runs as uid $proc_uid"

# ---- WebSocket: bipedctl from outside the container
ctl=${BIPEDCTL:-}
for c in build-test/clients/bipedctl build/clients/bipedctl; do
  [ -z "$ctl" ] && [ -x "$c" ] && ctl=$repo/$c
done
if [ -z "$ctl" ]; then
  podman cp "$ctr:/usr/local/bin/bipedctl" "$work/bipedctl"
  ctl=$work/bipedctl
fi
ws="ws://127.0.0.1:$port/ws"
"$ctl" --url "$ws" hello > "$work/hello.json" || die "bipedctl hello failed"
grep -q '"scenarios"' "$work/hello.json" || die "hello has no scenarios"
run_id=$("$ctl" --url "$ws" create steady --set controller=regulated --duration 2 --afap --quiet) ||
  die "bipedctl create failed"
"$ctl" --url "$ws" download "$run_id" --out "$work/run.csv" || die "bipedctl download failed"
"$ctl" --url "$ws" download "$run_id" --summary --out "$work/run.json" || die "bipedctl download --summary failed"
rows=$(( $(wc -l < "$work/run.csv") - 1 ))
[ "$rows" -ge 2000 ] || die "the trajectory CSV of a 2 s run has $rows rows, expected about 2000 (1 kHz)"
head -1 "$work/run.csv" | grep -q '^t,' || die "the trajectory CSV has no header starting with t"
grep -q '"steps"' "$work/run.json" || die "the summary has no steps"
say "WebSocket: $(basename "$ctl") created run $run_id (2 s, as fast as possible), downloaded $rows rows of CSV and its summary"
podman exec "$ctr" bipedctl --url "ws://127.0.0.1:$port/ws" --binary list >/dev/null ||
  die "the image's bipedctl cannot talk to the server"
echo "  ok: the image's own bipedctl lists the runs (protobuf frames)"

# ---- Kubernetes manifests
if ! command -v kubectl >/dev/null && apt-cache show kubernetes-client >/dev/null 2>&1; then
  apt_install kubernetes-client
fi
if command -v kubectl >/dev/null; then
  kubectl kustomize docker/k8s > "$work/server.yaml"
  kubectl kustomize docker/k8s/sweep > "$work/sweep.yaml"
  # decode every object (kubectl needs no cluster for --local); a reachable cluster is not used:
  # KUBECONFIG is empty, and a client-side apply dry run needs the cluster's API discovery
  for f in server sweep; do
    kubectl annotate --local -f "$work/$f.yaml" -o json biped.check/decoded=true > "$work/$f.json"
  done
  kubectl kustomize docker/k8s/sweep/gather |
    kubectl annotate --local -f - -o json biped.check/decoded=true > "$work/gather.json"
  kubectl annotate --local -f docker/k8s/ingress.yaml -o json biped.check/decoded=true >/dev/null
  say "Kubernetes: kubectl kustomize docker/k8s, docker/k8s/sweep and docker/k8s/sweep/gather render; every object decodes"
  /usr/bin/python3 docker/k8s_facts.py check "$work/server.json" "$work/sweep.json" "$work/gather.json" "$user"
  /usr/bin/python3 docker/k8s_facts.py probes "$work/server.json" | while read -r path probe_port; do
    [ "$probe_port" = 8080 ] || die "a probe asks port $probe_port, the image listens on 8080"
    curl -fsS --max-time 5 -o /dev/null "$url$path" || die "probe path $path is not served"
    echo "  ok: probe $path answers 200 on the running server"
  done

  # the sweep Job's pods, one per index, as the kubelet would run them; then the gather Job
  n=$(/usr/bin/python3 docker/k8s_facts.py completions "$work/sweep.json")
  mkdir -p "$work/configmap" "$work/results"
  chmod 0777 "$work/results"  # the pods' user writes here (fsGroup on a cluster)
  /usr/bin/python3 docker/k8s_facts.py configmap "$work/sweep.json" "$work/configmap"
  t_sweep=$(date +%s)
  for i in $(seq 0 $((n - 1))); do
    /usr/bin/python3 docker/k8s_facts.py pod-run "$work/sweep.json" biped-sweep "$i" \
      "$work/configmap" "$work/results" "$image" > "$work/pod.args"
    mapfile -d '' pod_args < "$work/pod.args"
    podman run "${pod_args[@]}" || die "sweep shard $i/$n failed"
  done
  /usr/bin/python3 docker/k8s_facts.py pod-run "$work/gather.json" biped-sweep-gather 0 \
    "$work/configmap" "$work/results" "$image" > "$work/pod.args"
  mapfile -d '' pod_args < "$work/pod.args"
  podman run "${pod_args[@]}" > "$work/gathered.csv" || die "the gather Job failed"
  podman run --rm --network=none --read-only --no-healthcheck -v "$work/configmap:/sweep:ro" "$image" \
    biped-sim sweep /sweep/sweep.json --jobs 2 --quiet > "$work/whole.csv" || die "the unsharded sweep failed"
  cmp -s "$work/gathered.csv" "$work/whole.csv" ||
    { diff "$work/gathered.csv" "$work/whole.csv" | head; die "the gathered shards differ from the unsharded sweep"; }
  cmp -s "$work/gathered.csv" "$work/results/results.csv" || die "results.csv differs from the gather Job's log"
  points=$(( $(wc -l < "$work/whole.csv") - 1 ))
  say "sweep Job: $n shards of $points points ran in the image as the manifest says, gathered table = unsharded biped-sim sweep ($(( $(date +%s) - t_sweep )) s)"
else
  say "SKIPPED the Kubernetes checks: kubectl is not installed and Debian has no package for it here"
fi

# ---- compose: podman-compose parses the file and shows what it would run
if command -v podman-compose >/dev/null; then
  (cd docker && podman-compose -p biped-compose-check -f compose.yaml --dry-run up -d) > "$work/compose.out" 2>&1 ||
    { cat "$work/compose.out"; die "podman-compose cannot read docker/compose.yaml"; }
  run_line=$(grep -E '^podman run ' "$work/compose.out") || { cat "$work/compose.out"; die "podman-compose planned no container"; }
  for want in "-p 8080:8080" "/data" "--restart unless-stopped" "--healthcheck-command" "--read-only" "BIPED_BIND=0.0.0.0"; do
    grep -q -- "$want" <<<"$run_line" || die "podman-compose's plan lacks '$want': $run_line"
  done
  say "compose: podman-compose --dry-run plans the service with its port, volume, restart policy and health check"
else
  say "SKIPPED the compose check: podman-compose is not installed"
fi

# ---- SIGTERM with a client connected
"$ctl" --url "$ws" follow "$("$ctl" --url "$ws" list | awk '$2 == "running" {print $1; exit}')" --rate 10 \
  > "$work/follow.csv" 2> "$work/follow.err" &
client_pid=$!
for _ in $(seq 1 50); do [ -s "$work/follow.csv" ] && break; sleep 0.1; done
[ -s "$work/follow.csv" ] || die "bipedctl follow received no frames"
t_term=$(date +%s%N)
podman kill --signal TERM "$ctr" >/dev/null
code=$(timeout $((shutdown_timeout + 5)) podman wait "$ctr") || die "the container did not exit within $((shutdown_timeout + 5)) s of SIGTERM"
term_ms=$(( ($(date +%s%N) - t_term) / 1000000 ))
wait "$client_pid" || true
client_pid=""
[ "$code" = 0 ] || { podman logs "$ctr" | tail -20; die "exit code $code after SIGTERM, expected 0"; }
grep -q "1001" "$work/follow.err" || die "the connected client was not closed with 1001: $(cat "$work/follow.err")"
# (the log is read whole first: `podman logs | grep -q` fails under pipefail when grep stops
# reading before podman has written everything)
podman logs "$ctr" > "$work/server.log" 2>&1 || true
grep -q "shutting down" "$work/server.log" ||
  { tail -20 "$work/server.log"; die "the server's log does not show the shutdown"; }
say "SIGTERM: exit code 0 after ${term_ms} ms; the connected client was closed: $(tr '\n' ' ' < "$work/follow.err")"

total_s=$(( $(date +%s) - t_start ))
say "passed: image ${size_mb} MB, build ${build_s} s ($([ -n "$prebuilt" ] && echo "programs from $prebuilt" || echo "from source")), total ${total_s} s"
