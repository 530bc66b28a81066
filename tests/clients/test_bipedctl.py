"""bipedctl against a real biped-server: every subcommand in JSON and binary mode, its errors,
and the exit codes documented in `bipedctl --help` and docs/clients.md."""
import csv
import io
import json
import signal
import subprocess
import time

import pytest

from conftest import Server, concat_shards, sim_sweep

EXIT_OK, EXIT_IO, EXIT_USAGE, EXIT_CONNECTION, EXIT_REFUSED, EXIT_NOT_FOUND, EXIT_FELL, EXIT_CANCELLED = range(8)

MODES = ["json", "binary"]


@pytest.fixture(params=MODES)
def ctl(request, bins, server):
    """Runs bipedctl in one encoding against the test server."""
    mode = ["--binary"] if request.param == "binary" else []

    def run(*args, url=None, timeout=60, check=None):
        cmd = [bins["bipedctl"], "--url", url or server.url, *mode, *args]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if check is not None:
            assert p.returncode == check, f"{cmd}: exit {p.returncode}\nstdout {p.stdout}\nstderr {p.stderr}"
        return p

    run.mode = request.param
    run.popen = lambda *args: subprocess.Popen([bins["bipedctl"], "--url", server.url, *mode, *args],
                                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return run


def test_help_lists_every_subcommand_and_exit_code(bins):
    p = subprocess.run([bins["bipedctl"], "--help"], capture_output=True, text=True, check=True)
    for word in ["hello", "list", "get", "create", "fork", "follow", "set", "control", "sweep", "cancel-sweep",
                 "download", "exit codes", "130", "--owner-token"]:
        assert word in p.stdout
    for sub in ["create", "fork", "follow", "set", "control", "sweep", "download", "list"]:
        h = subprocess.run([bins["bipedctl"], sub, "--help"], capture_output=True, text=True, check=True)
        assert h.stdout.startswith(f"usage: bipedctl {sub}"), h.stdout


def test_usage_errors_exit_2(bins, server):
    for args in (["nosuch"], [], ["--nosuch", "list"], ["control", "r1", "jump"], ["create", "--set", "x"],
                 ["follow"], ["fork"], ["list", "extra"], ["--url", "http://x", "list"], ["--owner-token"]):
        p = subprocess.run([bins["bipedctl"], "--url", server.url, *args], capture_output=True, text=True)
        assert p.returncode == EXIT_USAGE, (args, p.stderr)
        assert p.stderr.startswith("bipedctl: usage: "), p.stderr


def test_server_down_exits_3(ctl, down_url):
    for args in (["hello"], ["list"], ["sweep", "--grid", "stance_force=1400"], ["download", "r1"]):
        p = ctl(*args, url=down_url)
        assert p.returncode == EXIT_CONNECTION, (args, p.stderr)
        assert p.stderr.startswith("bipedctl: connection: "), p.stderr


def test_hello_and_list(ctl):
    hello = json.loads(ctl("hello", check=EXIT_OK).stdout)
    assert hello["schemaVersion"] == "biped.v1"
    demo = hello["demoRunId"]
    lines = ctl("list", check=EXIT_OK).stdout.splitlines()
    assert lines[0].split("\t") == ["id", "status", "scenario", "sim_time", "steps", "mean_speed", "pacing",
                                     "controller", "changed"]
    rows = {line.split("\t")[0]: line.split("\t") for line in lines[1:]}
    assert rows[demo][1] == "running" and rows[demo][2] == "steady" and rows[demo][6] == "REALTIME"
    runs = json.loads(ctl("list", "--json", check=EXIT_OK).stdout)["runs"]
    assert demo in [r["runId"] for r in runs]
    # the controller and the parameters off the defaults, as listRuns gives them
    info = next(r for r in runs if r["runId"] == demo)
    assert rows[demo][7] == info["controller"] != ""
    changed = {p["key"]: p.get("text", p.get("number")) for p in info.get("changedParams", [])}
    shown = dict(kv.split("=", 1) for kv in rows[demo][8].split(",")) if rows[demo][8] != "-" else {}
    assert set(shown) == set(changed)
    for key, value in changed.items():
        assert shown[key] == value if isinstance(value, str) else float(shown[key]) == value


def test_get_and_unknown_run(ctl):
    demo = json.loads(ctl("hello", check=EXIT_OK).stdout)["demoRunId"]
    info = json.loads(ctl("get", demo, check=EXIT_OK).stdout)
    assert info["runId"] == demo and info["status"] == "RUN_STATUS_RUNNING"
    assert {"key": "stance_force", "number": 1400} in info["params"]
    p = ctl("get", "r999999")
    assert p.returncode == EXIT_NOT_FOUND
    assert p.stderr.startswith("bipedctl: unknown_run: "), p.stderr


def test_create_runs_to_its_end_and_records_csv(ctl, tmp_path):
    out = tmp_path / "run.csv"
    summary = tmp_path / "summary.json"
    p = ctl("create", "steady", "--set", "controller=regulated", "--set", "stance_force=1450",
            "--duration", "2", "--speed", "2", "--csv", str(out), "--rate", "200", "--summary", str(summary),
            check=EXIT_OK)
    lines = p.stdout.splitlines()
    run_id = lines[0]
    assert run_id.startswith("r")
    final = lines[-1].split("\t")
    assert final[0] == run_id and final[1] == "finished" and float(final[2]) == pytest.approx(2.0)
    rows = list(csv.DictReader(io.StringIO(out.read_text())))
    times = [float(r["sim_time"]) for r in rows]
    # paused at creation, subscribed, then resumed: the recording starts at t = 0
    assert times[0] == 0.0 and times[-1] == pytest.approx(2.0)
    assert all(b > a for a, b in zip(times, times[1:]))
    # 200 frames per wall second at twice real time: one every 10 ms of simulated time; a
    # stalled reader's gaps are counted in `missed`
    seqs = [int(r["seq"]) for r in rows]
    assert seqs[-1] == 200 and all(int(r["missed"]) == int(r["seq"]) - i for i, r in enumerate(rows))
    assert len(rows) > 50
    assert {r["phase"] for r in rows} == {"flight", "stance"}
    s = json.loads(summary.read_text())
    assert s["scenario"] == "steady" and s["config"]["stance_force"] == 1450 and len(s["steps"]) >= 5
    # the recording agrees with the server's own trajectory download
    info = json.loads(ctl("get", run_id, check=EXIT_OK).stdout)
    assert info["status"] == "RUN_STATUS_FINISHED"
    traj = ctl("download", run_id, check=EXIT_OK).stdout.splitlines()
    assert len(traj) == 2002  # header and ticks 0..2000
    downloaded = json.loads(ctl("download", run_id, "--summary", check=EXIT_OK).stdout)
    assert downloaded == s and downloaded["outcome"] == "running" and downloaded["sim_time"] == 2.0


def test_create_refusals(ctl):
    p = ctl("create", "steady", "--set", "no_such_key=1", "--afap", "--duration", "1")
    assert p.returncode == EXIT_REFUSED
    assert p.stderr.startswith("bipedctl: invalid_parameter: ") and "no_such_key" in p.stderr
    p = ctl("create", "steady", "--set", "stance_force=99999", "--afap")
    assert p.returncode == EXIT_REFUSED and "stance_force" in p.stderr
    p = ctl("create", "no-such-scenario")
    assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: unknown_scenario: ")
    p = ctl("create", "--speed", "1e9")
    assert p.returncode == EXIT_REFUSED and "out_of_range" in p.stderr


def test_create_of_a_falling_run_exits_6(ctl):
    # too little swing-back: touchdowns scuff and the runner falls within 1.5 s (docs/reproduction.md)
    p = ctl("create", "steady", "--set", "controller=paper", "--set", "swing_back=0.4", "--afap",
            "--duration", "5")
    assert p.returncode == EXIT_FELL, p.stdout + p.stderr
    assert "\tfallen\t" in p.stdout.splitlines()[-1]


def test_live_control_of_a_run(ctl):
    owner = ctl.popen("create", "steady", "--paused", "--duration", "0")
    try:
        run_id = owner.stdout.readline().strip()
        assert run_id.startswith("r"), owner.stderr.read()
        assert ctl("step", run_id, "--steps", "250", check=EXIT_OK).stdout.split("\t")[1:] == ["paused", "0.25\n"]
        p = ctl("set", run_id, "stance_force=1500", "leg_extension=0.012", check=EXIT_OK)
        assert p.stdout.strip() == f"{run_id} t=0.25 stance_force=1500 leg_extension=0.012"
        p = ctl("set", run_id, "no_such_key=3")
        assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: invalid_parameter: ")
        p = ctl("set", run_id, "dt=0.002")
        assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: not_live: ")
        p = ctl("set", "r999999", "stance_force=1500")
        assert p.returncode == EXIT_NOT_FOUND
        p = ctl("resume", run_id, check=EXIT_OK)
        assert p.stdout.split("\t")[1] == "running"
        p = ctl("control", run_id, "resume")
        assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: invalid_state: ")
        rows = list(csv.DictReader(io.StringIO(ctl("follow", run_id, "--rate", "50", "--count", "5",
                                                   check=EXIT_OK).stdout)))
        assert len(rows) == 5
        times = [float(r["sim_time"]) for r in rows]
        assert all(b > a for a, b in zip(times, times[1:])) and times[0] >= 0.25
        assert ctl("pause", run_id, check=EXIT_OK).stdout.split("\t")[1] == "paused"
        assert ctl("reset", run_id, check=EXIT_OK).stdout.split("\t")[2].strip() == "0"
        assert ctl("stop", run_id, check=EXIT_OK).stdout.split("\t")[1] == "stopped"
        # the creating bipedctl sees the stop and ends with the run's final line
        out, err = owner.communicate(timeout=20)
        assert owner.returncode == EXIT_OK, err
        assert out.splitlines()[-1].split("\t")[:2] == [run_id, "stopped"]
        assert ctl("delete", run_id, check=EXIT_OK).stdout.split("\t")[1] == "deleted"
        assert ctl("get", run_id).returncode == EXIT_NOT_FOUND
        assert ctl("stop", run_id).returncode == EXIT_NOT_FOUND
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()


def test_ctrl_c_stops_the_run_create_made(ctl):
    owner = ctl.popen("create", "steady", "--duration", "0")
    try:
        run_id = owner.stdout.readline().strip()
        assert run_id.startswith("r"), owner.stderr.read()
        owner.send_signal(signal.SIGINT)
        _, err = owner.communicate(timeout=30)
        assert owner.returncode == 130 and err.splitlines()[-1] == "bipedctl: interrupted", err
        # stopped by bipedctl, not left to go on without its owner
        assert json.loads(ctl("get", run_id, check=EXIT_OK).stdout)["status"] == "RUN_STATUS_STOPPED"
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()


def test_owner_token_option_and_environment(ctl, bins, server):
    token = f"bipedctl-owner-{ctl.mode}-0123"
    assert json.loads(ctl("--owner-token", token, "hello", check=EXIT_OK).stdout)["ownerToken"] == token
    issued = json.loads(ctl("hello", check=EXIT_OK).stdout)["ownerToken"]
    assert len(issued) >= 16 and issued != token
    env = {"BIPED_URL": server.url, "BIPED_OWNER_TOKEN": token, "PATH": "/usr/bin:/bin"}
    p = subprocess.run([bins["bipedctl"], "hello"], capture_output=True, text=True, env=env, timeout=30)
    assert p.returncode == EXIT_OK and json.loads(p.stdout)["ownerToken"] == token
    # a token the server refuses: it says why, before anything else is asked
    for bad in ["short", "with spaces in the token"]:
        p = ctl("--owner-token", bad, "list")
        assert p.returncode == EXIT_REFUSED, p.stderr
        assert p.stderr.startswith("bipedctl: invalid_value: ") and "[field hello.ownerToken]" in p.stderr
        assert "id\tstatus" not in p.stdout


def test_the_owner_token_create_prints_takes_its_run_back(ctl, bins):
    grace = 2.0
    s = Server(bins["server"], "--orphan-grace-s", str(grace))
    mode = ["--binary"] if ctl.mode == "binary" else []

    def run(*args, check=None):
        p = subprocess.run([bins["bipedctl"], "--url", s.url, *mode, *args], capture_output=True, text=True,
                           timeout=60)
        if check is not None:
            assert p.returncode == check, f"{args}: exit {p.returncode}\n{p.stdout}\n{p.stderr}"
        return p

    def status(run_id):
        return json.loads(run("get", run_id, check=EXIT_OK).stdout)["status"]

    owner = subprocess.Popen([bins["bipedctl"], "--url", s.url, *mode, "create", "steady", "--duration", "0",
                              "--set", "controller=regulated"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        run_id = owner.stdout.readline().strip()
        told = owner.stderr.readline()
        assert told.startswith(f"{run_id}: owner token "), told
        token = told.split()[3].rstrip(";")
        assert f"--owner-token {token} follow {run_id}" in told
        assert json.loads(run("--owner-token", token, "hello", check=EXIT_OK).stdout)["ownerToken"] == token
        # a lost connection (a killed bipedctl sends no stop): the run goes on without its owner
        owner.kill()
        owner.wait()
        assert status(run_id) == "RUN_STATUS_RUNNING"
        # a connection presenting the token holds it past the grace
        rows = run("--owner-token", token, "follow", run_id, "--rate", "5", "--for", str(grace + 1.5),
                   check=EXIT_OK).stdout.splitlines()
        assert len(rows) > 5
        assert status(run_id) == "RUN_STATUS_RUNNING"
        assert run("--owner-token", token, "pause", run_id, check=EXIT_OK).stdout.split("\t")[1] == "paused"
        assert run("--owner-token", token, "resume", run_id, check=EXIT_OK).stdout.split("\t")[1] == "running"
        # once no connection presents it, the run pauses after the grace
        deadline = time.time() + grace + 15
        while status(run_id) == "RUN_STATUS_RUNNING":
            assert time.time() < deadline, "the run of an owner away went on past the grace"
            time.sleep(0.2)
        assert status(run_id) == "RUN_STATUS_PAUSED"
        run("--owner-token", token, "stop", run_id, check=EXIT_OK)
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()
        s.stop()


def test_the_demo_refuses_steering_and_a_fork_of_it_is_steerable(ctl):
    demo = json.loads(ctl("hello", check=EXIT_OK).stdout)["demoRunId"]
    assert json.loads(ctl("get", demo, check=EXIT_OK).stdout)["demo"] is True
    for args, field in [(["pause", demo], "controlRun.runId"), (["stop", demo], "controlRun.runId"),
                        (["set", demo, "stance_force=1500"], "setParams.runId")]:
        p = ctl(*args)
        assert p.returncode == EXIT_REFUSED, (args, p.stderr)
        assert p.stderr.startswith("bipedctl: forbidden: ") and f"[field {field}]" in p.stderr, p.stderr
    forker = ctl.popen("fork", demo, "--paused")
    try:
        fork_id = forker.stdout.readline().strip()
        assert fork_id.startswith("r") and fork_id != demo, forker.stderr.read()
        info = json.loads(ctl("get", fork_id, check=EXIT_OK).stdout)
        assert info["forkedFrom"] == demo and info["forkedAtSimTime"] > 0 and "demo" not in info
        assert info["status"] == "RUN_STATUS_PAUSED"
        stepped = ctl("step", fork_id, "--steps", "100", check=EXIT_OK).stdout.split("\t")
        assert float(stepped[2]) == pytest.approx(info["forkedAtSimTime"] + 0.1)
        ctl("set", fork_id, "stance_force=1500", check=EXIT_OK)
        assert ctl("resume", fork_id, check=EXIT_OK).stdout.split("\t")[1] == "running"
        assert ctl("stop", fork_id, check=EXIT_OK).stdout.split("\t")[1] == "stopped"
        out, err = forker.communicate(timeout=20)
        assert forker.returncode == EXIT_OK, err
        assert out.splitlines()[-1].split("\t")[:2] == [fork_id, "stopped"]
    finally:
        if forker.poll() is None:
            forker.kill()
            forker.wait()
    # the demo went on untouched
    demo_info = json.loads(ctl("get", demo, check=EXIT_OK).stdout)
    assert demo_info["status"] == "RUN_STATUS_RUNNING"
    assert {"key": "stance_force", "number": 1400} in demo_info["params"]
    # create --fork-of is the same; a fork takes the run's own parameters
    p = ctl("create", "--fork-of", demo, "--set", "stance_force=1500")
    assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: invalid_value: ")
    assert "[field createRun.params]" in p.stderr
    p = ctl("fork", "r999999")
    assert p.returncode == EXIT_NOT_FOUND and "[field createRun.forkOf]" in p.stderr


def test_client_keys_belong_to_their_owner(ctl):
    token = f"keys-{ctl.mode}-{time.time_ns()}"
    key = f"study-{ctl.mode}-{time.time_ns()}"
    same = ["create", "steady", "--afap", "--duration", "0.5", "--key", key, "--quiet"]
    first = ctl("--owner-token", token, *same, check=EXIT_OK).stdout.strip()
    # a retry from another bipedctl of the same owner joins the run
    assert ctl("--owner-token", token, *same, check=EXIT_OK).stdout.strip() == first
    p = ctl("--owner-token", token, "create", "steady", "--afap", "--duration", "0.7", "--key", key)
    assert p.returncode == EXIT_REFUSED, p.stderr
    assert p.stderr.startswith("bipedctl: conflict: ") and "[field createRun.clientKey]" in p.stderr
    # another owner's keys are its own
    assert ctl(*same, check=EXIT_OK).stdout.strip() != first


def test_follow_until_the_run_ends_with_events(ctl, tmp_path):
    # created paused and resumed once the follower is subscribed, so that a slow
    # machine (sanitizers) cannot let the run pass its touchdowns before the follower joins
    owner = ctl.popen("create", "steady", "--speed", "4", "--duration", "1.5", "--paused")
    follower = None
    try:
        run_id = owner.stdout.readline().strip()
        out = tmp_path / "f.csv"
        follower = ctl.popen("follow", run_id, "--rate", "40", "--csv", str(out), "--events")
        deadline = time.time() + 60
        while time.time() < deadline and json.loads(ctl("get", run_id, check=EXIT_OK).stdout).get("subscribers", 0) < 1:
            assert follower.poll() is None, follower.stderr.read()
            time.sleep(0.05)
        ctl("resume", run_id, check=EXIT_OK)
        _, stderr = follower.communicate(timeout=120)
        p = subprocess.CompletedProcess(follower.args, follower.returncode, "", stderr)
        assert p.returncode == EXIT_OK, stderr
        rows = list(csv.DictReader(io.StringIO(out.read_text())))
        # 40 frames per wall second at 4x: every 0.1 s of simulated time, so the end is on the grid
        assert float(rows[-1]["sim_time"]) == pytest.approx(1.5)
        events = p.stderr.splitlines()
        assert any(e.startswith("event TOUCHDOWN") for e in events)
        assert events[-1].startswith("event FINISHED")
        assert owner.wait(timeout=20) == EXIT_OK
    finally:
        for proc in (owner, follower):
            if proc is not None and proc.poll() is None:
                proc.kill()


def test_follow_for_wall_seconds(ctl):
    demo = json.loads(ctl("hello", check=EXIT_OK).stdout)["demoRunId"]
    t0 = time.time()
    rows = ctl("follow", demo, "--rate", "10", "--for", "0.6", check=EXIT_OK).stdout.splitlines()
    assert 0.5 < time.time() - t0 < 10
    assert rows[0].startswith("sim_time,seq,missed") and len(rows) >= 3


def test_download_errors(ctl, tmp_path):
    p = ctl("download", "r999999")
    assert p.returncode == EXIT_NOT_FOUND and p.stderr.startswith("bipedctl: unknown_run: ")
    p = ctl("download", "r1", "--out", str(tmp_path / "no" / "such" / "dir.csv"))
    assert p.returncode == EXIT_IO and p.stderr.startswith("bipedctl: io: ")


SWEEP = {"scenario": "steady", "set": {"controller": "regulated", "dt": 0.004}, "duration": 4,
         "speed_window": 2, "settle_steps": 2,
         "grid": [{"key": "stance_force", "values": [1300, 1400, 1500]},
                  {"key": "initial_speed", "values": [2.8, 3.2]}]}


def test_sweep_file_table_equals_biped_sim_and_its_shards(ctl, bins, tmp_path):
    spec = tmp_path / "sweep.json"
    spec.write_text(json.dumps(SWEEP))
    expected = sim_sweep(bins, spec)
    assert len(expected.splitlines()) == 7
    out = tmp_path / "table.csv"
    p = ctl("sweep", str(spec), "--out", str(out), check=EXIT_OK)
    assert out.read_text() == expected
    assert "6/6 points" in p.stderr
    shards = [ctl("sweep", str(spec), "--shard", f"{i}/4", "--quiet", check=EXIT_OK).stdout for i in range(4)]
    assert [len(s.splitlines()) - 1 for s in shards] == [2, 2, 1, 1]
    assert concat_shards(shards) == expected
    # each shard also equals biped-sim's shard
    assert shards[1] == sim_sweep(bins, spec, "--shard", "1/4")


def test_sweep_grid_from_the_command_line(ctl, bins, tmp_path):
    p = ctl("sweep", "--scenario", "steady", "--set", "controller=regulated", "--set", "dt=0.004",
            "--duration", "4", "--speed-window", "2", "--settle-steps", "2",
            "--grid", "stance_force=1300,1400,1500", "--grid", "initial_speed=2.8,3.2", "--quiet",
            check=EXIT_OK)
    spec = tmp_path / "sweep.json"
    spec.write_text(json.dumps(SWEEP))
    assert p.stdout == sim_sweep(bins, spec)


def test_sweep_refusals(ctl, tmp_path):
    p = ctl("sweep", "--grid", "no_such_key=1,2")
    assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: invalid_parameter: ")
    p = ctl("sweep", "--grid", "stance_force=1400,abc")
    assert p.returncode == EXIT_REFUSED and "invalid_parameter" in p.stderr
    # a control character in a value reaches the server, which names it: not dropped on the way
    p = ctl("sweep", "--grid", "stance_force=1400", "--set", "controller=regu\x01lated")
    assert p.returncode == EXIT_REFUSED and "invalid_parameter" in p.stderr, p.stderr
    assert "\\u0001" in p.stderr or "\x01" in p.stderr, p.stderr
    p = ctl("sweep", "--grid", "stance_force=1400", "--shard", "3/2")
    assert p.returncode == EXIT_REFUSED and p.stderr.startswith("bipedctl: out_of_range: ")
    p = ctl("sweep", str(tmp_path / "missing.json"))
    assert p.returncode == EXIT_IO
    p = ctl("cancel-sweep", "w999999")
    assert p.returncode == EXIT_NOT_FOUND and p.stderr.startswith("bipedctl: unknown_sweep: ")


def test_sweep_cancelled_by_another_client(ctl, tmp_path):
    big = {"scenario": "steady", "duration": 30, "grid": [{"key": "stance_force", "values": list(range(1200, 1600))}]}
    spec = tmp_path / "big.json"
    spec.write_text(json.dumps(big))
    sweeper = ctl.popen("sweep", str(spec))
    try:
        # the sweep id is on the first progress line
        first = sweeper.stderr.readline()
        assert first.startswith("sweep w"), first
        sweep_id = first.split()[1].rstrip(":")
        p = ctl("cancel-sweep", sweep_id, check=EXIT_OK)
        assert p.stdout.startswith(f"{sweep_id}\tcancelled\t")
        out, err = sweeper.communicate(timeout=60)
        assert sweeper.returncode == EXIT_CANCELLED, err
        assert "(cancelled)" in err
        rows = out.splitlines()
        assert rows[0].startswith("index,stance_force,outcome") and len(rows) - 1 < 400
    finally:
        if sweeper.poll() is None:
            sweeper.kill()


def test_token_and_environment(ctl, bins, server):
    # a server without a token ignores one sent
    assert json.loads(ctl("--token", "s3cret-token", "hello", check=EXIT_OK).stdout)["schemaVersion"] == "biped.v1"
    env = {"BIPED_URL": server.url, "BIPED_TOKEN": "s3cret-token", "PATH": "/usr/bin:/bin"}
    p = subprocess.run([bins["bipedctl"], "list"], capture_output=True, text=True, env=env, timeout=30)
    assert p.returncode == EXIT_OK and p.stdout.startswith("id\tstatus")


def test_a_token_protected_server(bins):
    guarded = Server(bins["server"], "--token", "s3cret-token")
    try:
        def run(*args):
            return subprocess.run([bins["bipedctl"], "--url", guarded.url, *args], capture_output=True, text=True,
                                  timeout=60)
        # without it, or with a wrong one: a connection error that says why
        p = run("hello")
        assert p.returncode == EXIT_CONNECTION and "401" in p.stderr and "--token" in p.stderr, p.stderr
        p = run("--token", "wrong-token", "list")
        assert p.returncode == EXIT_CONNECTION and "refused" in p.stderr, p.stderr
        # with it: the API and the downloads work
        p = run("--token", "s3cret-token", "create", "steady", "--duration", "0.5", "--afap")
        assert p.returncode == EXIT_OK, p.stderr
        run_id = p.stdout.splitlines()[0]
        p = run("--token", "s3cret-token", "download", run_id)
        assert p.returncode == EXIT_OK and p.stdout.startswith("t,x,z"), p.stderr
        p = run("download", run_id)
        assert p.returncode != EXIT_OK and "401" in p.stderr, p.stderr
    finally:
        guarded.stop()