#!/bin/bash
# Tests biped-sweep-slurm on a real one-node Slurm cluster of its own.
#
#   slurm/test.sh BIPED_SIM        (the biped-sim binary, or a build folder holding core/biped-sim)
#
# Installs slurmctld, slurmd, slurm-client and munge with apt-get when they are missing. Starts
# munged, slurmctld and slurmd with a private configuration, ports and folders under a temporary
# directory, and stops them by PID when it ends, failed or not. Then:
#   1. a 64-point sweep as an 8-task array gives, after its merge job, the table of a
#      single-process biped-sim sweep, byte for byte;
#   2. one array task cancelled mid-run leaves no part, its merge never runs, a merge by hand
#      refuses naming the missing part, and --retry resubmits only that task and gives the same table;
#   3. damaged parts (a changed byte; rows out of order or a row lost, with a matching checksum; a
#      lost checksum) are refused by name, and --retry recomputes exactly those.
# Prints the throughput of the single process and of the array. SLURM_TEST_DURATION sets the
# simulated seconds of each point (default 600: each task runs for seconds, so it can be cancelled
# while running); SLURM_TEST_KEEP=1 keeps the temporary directory.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
launcher=$here/biped-sweep-slurm
python=/usr/bin/python3
start_time=$(date +%s.%N)

fail() { echo "FAIL: $*" >&2; exit 1; }
step() { echo "== $*"; }
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.2f", b - a }'; }

[ $# -eq 1 ] || { echo "usage: $0 BIPED_SIM|BUILD_DIR" >&2; exit 2; }
sim=$1
[ -d "$sim" ] && sim=$sim/core/biped-sim
[ -x "$sim" ] || fail "no biped-sim binary at '$sim'"
sim=$(cd "$(dirname "$sim")" && pwd)/$(basename "$sim")

# --- Slurm and munge, installed when missing ---------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null ||
   ! command -v munged >/dev/null; then
  step "installing slurmctld slurmd slurm-client munge"
  sudo=; [ "$(id -u)" -eq 0 ] || sudo=sudo
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends \
    slurmctld slurmd slurm-client munge >/dev/null
fi
[ "$(id -u)" -eq 0 ] || fail "the private cluster's daemons run as root: run this test as root"
[ -r /etc/munge/munge.key ] || fail "no munge key at /etc/munge/munge.key"

# --- a private one-node cluster -----------------------------------------------------------------
tmp=$(mktemp -d /tmp/biped-slurm-test.XXXXXX)
chmod 755 "$tmp"  # munged runs as the munge user and must reach its folder
cluster=$tmp/cluster
mkdir -p "$cluster"/{state,spool,log,run}
install -d -o munge -g munge -m 755 "$cluster/munge"          # its socket: reachable by all
install -d -o munge -g munge -m 700 "$cluster/munge/private"  # its seed and log

stop_cluster() {
  local status=$?
  set +e
  if [ -n "${SLURM_CONF:-}" ] && [ -f "$cluster/run/slurmctld.pid" ]; then
    scancel --quiet --user=root 2>/dev/null
  fi
  for pidfile in "$cluster/run/slurmd.pid" "$cluster/run/slurmctld.pid" "$cluster/munge/munged.pid"; do
    [ -f "$pidfile" ] || continue
    pid=$(cat "$pidfile")
    kill "$pid" 2>/dev/null
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$pid" 2>/dev/null
  done
  if [ "$status" -ne 0 ]; then
    for log in "$cluster"/log/*.log; do echo "--- $log (last lines)"; tail -n 15 "$log"; done >&2
  fi
  if [ "${SLURM_TEST_KEEP:-0}" = 1 ] || [ "$status" -ne 0 ]; then
    echo "kept $tmp" >&2
  else
    rm -rf "$tmp"
  fi
  echo "slurm test took $(elapsed "$start_time") s"
  exit "$status"
}
trap stop_cluster EXIT
trap 'exit 130' INT TERM

# two free TCP ports, so that two runs of this test cannot collide
read -r ctld_port slurmd_port < <("$python" -c '
import socket
socks = [socket.socket() for _ in range(2)]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))')

cpus=$(nproc)
cat > "$cluster/slurm.conf" <<EOF
ClusterName=bipedtest
SlurmctldHost=localhost
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$cluster/munge/munge.socket
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0
MailProg=/bin/true
ReturnToService=2
MinJobAge=3600
KillWait=2
StateSaveLocation=$cluster/state
SlurmdSpoolDir=$cluster/spool
SlurmctldPidFile=$cluster/run/slurmctld.pid
SlurmdPidFile=$cluster/run/slurmd.pid
SlurmctldLogFile=$cluster/log/slurmctld.log
SlurmdLogFile=$cluster/log/slurmd.log
NodeName=localhost CPUs=$cpus State=UNKNOWN
PartitionName=sweeps Nodes=localhost Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:4
EOF
export SLURM_CONF=$cluster/slurm.conf

step "starting munged, slurmctld and slurmd (ports $ctld_port, $slurmd_port) in $cluster"
runuser -u munge -- /usr/sbin/munged --socket="$cluster/munge/munge.socket" \
  --pid-file="$cluster/munge/munged.pid" --log-file="$cluster/munge/private/munged.log" \
  --seed-file="$cluster/munge/private/munged.seed"
/usr/sbin/slurmctld -f "$SLURM_CONF"
/usr/sbin/slurmd -f "$SLURM_CONF" -N localhost
for _ in $(seq 300); do
  [ "$(sinfo -h -n localhost -o %T 2>/dev/null)" = idle ] && break
  sleep 0.1
done
[ "$(sinfo -h -n localhost -o %T 2>/dev/null)" = idle ] || fail "the node did not come up idle"

# --- helpers ------------------------------------------------------------------------------------

# the state of job (or array task) $1, "GONE" when Slurm no longer knows it
job_state() {
  local s
  s=$(scontrol -o show job "$1" 2>/dev/null | grep -o 'JobState=[A-Z_]*' | head -n 1) || true
  s=${s#JobState=}
  echo "${s:-GONE}"
}

# waits until job $1 has ended (not pending, configuring or running); prints its final state
wait_job() {
  local state
  for _ in $(seq 1800); do
    state=$(job_state "$1")
    case $state in PENDING|CONFIGURING|RUNNING|COMPLETING) sleep 0.1 ;; *) echo "$state"; return ;; esac
  done
  fail "job $1 did not end within 180 s"
}

# waits until no task of array job $1 is pending or running
wait_array() {
  for _ in $(seq 1800); do
    [ -z "$(squeue -h -r -j "$1" -t PENDING,CONFIGURING,RUNNING,COMPLETING -o %i 2>/dev/null)" ] && return
    sleep 0.1
  done
  fail "array job $1 did not end within 180 s"
}

# job ids from the launcher's output ("array job 12: ...", "merge job 13: ...")
job_id() { sed -n "s/^$1 job \([0-9]*\):.*/\1/p" <<<"$2"; }

indent() { while IFS= read -r line; do echo "   $line"; done <<<"$1"; }

expect_refusal() {  # expect_refusal DIR TEXT...: the merge of DIR fails and names each TEXT
  local out rc=0 text
  out=$("$launcher" --merge "$1" 2>&1) || rc=$?
  [ "$rc" -eq 1 ] || fail "merge of $1 exited $rc, expected 1: $out"
  [ ! -e "$1/results.csv" ] || fail "a refused merge left $1/results.csv"
  shift
  for text in "$@"; do
    grep -qF -- "$text" <<<"$out" || fail "merge refusal does not say '$text': $out"
  done
  echo "   refused: $out"
}

# --- the sweep and its single-process table -----------------------------------------------------
duration=${SLURM_TEST_DURATION:-600}
cat > "$tmp/sweep.json" <<EOF
{"scenario": "steady", "set": {"controller": "regulated", "dt": 0.004}, "duration": $duration,
 "grid": [{"key": "stance_force", "values": [1050, 1150, 1250, 1350, 1450, 1550, 1650, 1750]},
          {"key": "target_speed", "values": [2.5, 2.75, 3.0, 3.25, 3.5, 3.75, 4.0, 4.25]}]}
EOF
points=64

step "single-process sweep of $points points, $duration s each"
t0=$(now)
"$sim" sweep "$tmp/sweep.json" --out "$tmp/single.csv" --quiet
single_s=$(elapsed "$t0")
[ "$(wc -l < "$tmp/single.csv")" -eq $((points + 1)) ] || fail "single.csv has not $points rows"

step "dry run prints the job scripts and submits nothing"
dry=$("$launcher" "$tmp/sweep.json" --tasks 8 --out "$tmp/dry" --biped-sim "$sim" --dry-run)
grep -qF -- "--shard \"\$i/8\"" <<<"$dry" || fail "dry run shows no shard command: $dry"
grep -qF -- "--array 0-7" <<<"$dry" || fail "dry run shows no 0-7 array: $dry"
[ ! -e "$tmp/dry" ] || fail "dry run created its output folder"
[ -z "$(squeue -h -o %i)" ] || fail "dry run submitted a job"

step "a bad sweep is refused on the submit host, naming the point and key"
echo '{"scenario": "steady", "grid": {"stance_force": [1400, 500]}}' > "$tmp/bad.json"
rc=0; out=$("$launcher" "$tmp/bad.json" --tasks 2 --out "$tmp/bad" --biped-sim "$sim" 2>&1) || rc=$?
[ "$rc" -eq 2 ] || fail "a bad sweep exited $rc, expected 2: $out"
grep -qF "point 1: stance_force" <<<"$out" || fail "the refusal does not name the point: $out"
[ ! -e "$tmp/bad" ] || fail "a bad sweep created its folder"
[ -z "$(squeue -h -o %i)" ] || fail "a bad sweep submitted a job"

# --- 1. the 8-task array equals the single process ----------------------------------------------
step "8-task array and its merge"
t0=$(now)
out=$("$launcher" "$tmp/sweep.json" --tasks 8 --out "$tmp/run1" --biped-sim "$sim")
indent "$out"
array=$(job_id array "$out"); merge=$(job_id merge "$out")
if [ -z "$array" ] || [ -z "$merge" ]; then fail "no job ids in: $out"; fi
state=$(wait_job "$merge")
array_s=$(elapsed "$t0")
[ "$state" = COMPLETED ] || fail "merge job $merge ended $state"
cmp "$tmp/single.csv" "$tmp/run1/results.csv" || fail "run1/results.csv differs from the single-process table"
"$python" - "$tmp/run1/manifest.json" "$sim" <<'EOF' || fail "manifest.json does not record the sweep"
import json, subprocess, sys
m = json.load(open(sys.argv[1]))
version = subprocess.run([sys.argv[2], "version"], capture_output=True, text=True).stdout.split()[1]
assert m["biped_sim_version"] == version, m["biped_sim_version"]
assert m["points"] == 64 and m["tasks"] == 8
assert m["parameters"]["controller"] == "regulated" and m["parameters"]["dt"] == 0.004
assert len(m["parameters"]) == len(subprocess.run([sys.argv[2], "params"], capture_output=True,
                                                  text=True).stdout.splitlines())
EOF
echo "   results.csv equals the single-process table; manifest.json records version and parameters"
rc=0; "$launcher" "$tmp/sweep.json" --tasks 8 --out "$tmp/run1" --biped-sim "$sim" 2>/dev/null || rc=$?
[ "$rc" -eq 2 ] || fail "a second launch into run1 exited $rc, expected 2 (the folder holds a sweep)"

# --retry DIR must resubmit exactly TASKS (as the launcher prints them) and, after its merge,
# give the single-process table
retry_and_compare() {  # run folder under $tmp, tasks
  local out state
  out=$("$launcher" --retry "$tmp/$1")
  indent "$out"
  grep -q "^array job [0-9]*: tasks $2 of 8" <<<"$out" || fail "--retry did not resubmit exactly tasks $2: $out"
  state=$(wait_job "$(job_id merge "$out")")
  [ "$state" = COMPLETED ] || fail "the retry's merge ended $state"
  cmp "$tmp/single.csv" "$tmp/$1/results.csv" || fail "$1/results.csv after --retry differs"
  echo "   after --retry results.csv equals the single-process table"
}

# --- 2. a task cancelled mid-run, then --retry --------------------------------------------------
step "array with task 3 cancelled while it runs"
out=$("$launcher" "$tmp/sweep.json" --tasks 8 --out "$tmp/run2" --biped-sim "$sim")
indent "$out"
array=$(job_id array "$out"); merge=$(job_id merge "$out")
for _ in $(seq 600); do
  state=$(job_state "${array}_3")
  [ "$state" = PENDING ] || [ "$state" = GONE ] || break
  sleep 0.05
done
[ "$state" = RUNNING ] || fail "task ${array}_3 is $state, not running, when it should be cancelled"
log=$tmp/run2/logs/task-3-job-$array.out
for _ in $(seq 600); do grep -q "^task 3: shard 3/8 started" "$log" 2>/dev/null && break; sleep 0.05; done
sleep 0.3  # biped-sim is computing the shard now
scancel "${array}_3"
wait_array "$array"
state=$(job_state "${array}_3")
[ "$state" = CANCELLED ] || fail "task ${array}_3 ended $state, not CANCELLED: it finished before the cancel"
[ ! -e "$tmp/run2/part-3.csv" ] || fail "a cancelled task left part-3.csv"
for i in 0 1 2 4 5 6 7; do [ -s "$tmp/run2/part-$i.csv" ] || fail "run2 lacks part-$i.csv"; done
state=$(wait_job "$merge")
[ "$state" != COMPLETED ] || fail "the merge ran although task 3 was cancelled"
[ ! -e "$tmp/run2/results.csv" ] || fail "results.csv written without part 3"
echo "   task 3 cancelled, merge job $merge $state, no results.csv"
expect_refusal "$tmp/run2" "part-3.csv is missing"

retry_and_compare run2 "3"

# --- 3. damaged parts are refused by name and recomputed by --retry -----------------------------
step "damaged parts"
cp -a "$tmp/run1" "$tmp/run3"
"$python" - "$tmp/run3" <<'EOF'
import hashlib, json, os, sys
d = sys.argv[1]
os.unlink(os.path.join(d, "results.csv"))
os.unlink(os.path.join(d, "jobs.json"))  # run1's jobs are not this folder's
# part 5: one changed byte in the last row
p5 = os.path.join(d, "part-5.csv")
data = bytearray(open(p5, "rb").read())
data[-3] = ord("0") if data[-3] != ord("0") else ord("1")
open(p5, "wb").write(data)
# part 6: its last row lost, with a checksum that matches what is left
p6 = os.path.join(d, "part-6.csv")
lines = open(p6, "rb").read().split(b"\n")
open(p6, "wb").write(b"\n".join(lines[:-2]) + b"\n")
open(p6 + ".sha256", "w").write("%s  part-6.csv\n" % hashlib.sha256(open(p6, "rb").read()).hexdigest())
# part 4: its first two rows swapped, with a matching checksum
p4 = os.path.join(d, "part-4.csv")
lines = open(p4, "rb").read().split(b"\n")
lines[1], lines[2] = lines[2], lines[1]
open(p4, "wb").write(b"\n".join(lines))
open(p4 + ".sha256", "w").write("%s  part-4.csv\n" % hashlib.sha256(open(p4, "rb").read()).hexdigest())
# part 2: its checksum lost
os.unlink(os.path.join(d, "part-2.csv.sha256"))
EOF
expect_refusal "$tmp/run3" "part-2.csv is damaged: no checksum" \
  "part-4.csv is damaged: row 1 has index '12', expected 4" "part-5.csv is damaged: its SHA-256" \
  "part-6.csv is damaged: 7 rows, expected 8"
retry_and_compare run3 "2,4-6"

awk -v n=$points -v s="$single_s" -v a="$array_s" -v c="$cpus" 'BEGIN {
  printf "throughput, %d points of the test sweep: single process %.1f points/s (%.2f s); 8-task array on %d CPUs %.1f points/s (%.2f s, submit to merged)\n", n, n / s, s, c, n / a, a }'
echo "PASS"
