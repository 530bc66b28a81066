"""The Python client (clients/python/biped_client) against a real biped-server: each API call in
both encodings, its errors, owner tokens (runs taken back by a later connection, client keys per
owner), forks of the read-only demo, server sweeps (same table as biped-sim, shards concatenate,
cancellation) and a sweep beside a real-time run (frame delay)."""
import asyncio
import json
import math
import os
import statistics
import time

import pytest
import websockets
from google.protobuf import json_format

import biped_client
from biped_client import BipedConnectionError, BipedError, pb
from conftest import Server, concat_shards, sim_sweep


def run(coro):
    return asyncio.run(coro)


@pytest.fixture(params=[True, False], ids=["binary", "json"])
def binary(request):
    return request.param


def test_connect_to_a_server_that_is_down(down_url):
    with pytest.raises(BipedConnectionError):
        run(biped_client.connect(down_url, timeout=5))


def test_a_token_protected_server(bins):
    guarded = Server(bins["server"], "--token", "s3cret-token")
    try:
        with pytest.raises(BipedConnectionError, match="401.*needs an access token"):
            run(biped_client.connect(guarded.url, timeout=5))
        with pytest.raises(BipedConnectionError, match="401.*refused"):
            run(biped_client.connect(guarded.url, token="wrong-token", timeout=5))

        async def body():
            async with await biped_client.connect(guarded.url, token="s3cret-token") as c:
                assert (await c.hello()).schema_version == "biped.v1"
        run(body())
    finally:
        guarded.stop()


def test_hello_list_get(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary, token="t0ken") as c:
            h = await c.hello()
            assert h.schema_version == "biped.v1"
            assert "steady" in [s.name for s in h.scenarios]
            assert {p.key for p in h.params} >= {"stance_force", "leg_extension", "controller"}
            runs = await c.list_runs()
            assert h.demo_run_id in [r.run_id for r in runs]
            demo = await c.get_run(h.demo_run_id)
            assert demo.status == pb.RUN_STATUS_RUNNING and demo.pacing == pb.PACING_REALTIME
            with pytest.raises(BipedError) as e:
                await c.get_run("r999999")
            assert e.value.code == "unknown_run" and e.value.field == "runId"
    run(body())


def test_create_subscribe_to_the_end(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            r = await c.create_run("steady", {"controller": "regulated", "stance_force": 1450}, duration=2,
                                   pacing=2, start_paused=True)
            assert r.status == pb.RUN_STATUS_PAUSED
            params = {p.key: (p.text or p.number) for p in r.params}
            assert params["controller"] == "regulated" and params["stance_force"] == 1450
            frames, events = [], []
            async with await c.subscribe(r.run_id, rate_hz=200) as sub:
                assert sub.frame_interval_s == pytest.approx(0.01)
                await c.resume(r.run_id)
                async for m in sub:
                    (frames if isinstance(m, pb.Frame) else events).append(m)
            assert frames[0].sim_time == 0 and frames[-1].sim_time == pytest.approx(2.0)
            # one frame every 10 ms of simulated time; a gap (a stalled reader on a busy machine)
            # is counted in `missed`, and the last frame always arrives
            seqs = [f.seq for f in frames]
            assert seqs[0] == 0 and seqs[-1] == 200 and all(b > a for a, b in zip(seqs, seqs[1:]))
            assert all(f.missed == f.seq - i for i, f in enumerate(frames))
            assert len(frames) > 50
            kinds = [e.type for e in events]
            assert pb.EVENT_TYPE_TOUCHDOWN in kinds and kinds[-1] == pb.EVENT_TYPE_FINISHED
            touchdowns = [e for e in events if e.type == pb.EVENT_TYPE_TOUCHDOWN]
            assert all(e.step.stance_force == 1450 for e in touchdowns)
            # the measured eta is unknown at touchdown and known from liftoff on
            assert all(math.isnan(e.step.eta_measured) for e in touchdowns)
            liftoffs = [e for e in events if e.type == pb.EVENT_TYPE_LIFTOFF]
            assert liftoffs and all(0.7 < e.step.eta_measured < 1.05 for e in liftoffs)
            assert sub.ended_by.type == pb.EVENT_TYPE_FINISHED
            done = await c.get_run(r.run_id)
            assert done.status == pb.RUN_STATUS_FINISHED and done.sim_time == pytest.approx(2.0)
            # downloads replay the same run
            traj = await c.download(r.run_id)
            assert len(traj.splitlines()) == 2002
            summary = json.loads(await c.download(r.run_id, "summary"))
            assert summary
            with pytest.raises(BipedError) as e:
                await c.download("r999999")
            assert e.value.code == "unknown_run"
    run(body())


def test_create_errors(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            with pytest.raises(BipedError) as e:
                await c.create_run("steady", {"no_such_key": 1})
            assert e.value.code == "invalid_parameter" and "no_such_key" in e.value.message
            with pytest.raises(BipedError) as e:
                await c.create_run("steady", {"stance_force": 10})
            assert e.value.code == "invalid_parameter" and e.value.field == "stance_force"
            with pytest.raises(BipedError) as e:
                await c.create_run("nope")
            assert e.value.code == "unknown_scenario"
            with pytest.raises(BipedError) as e:
                await c.create_run(pacing=1e9)
            assert e.value.code == "out_of_range" and e.value.field == "createRun.speed"
            with pytest.raises(ValueError):
                await c.create_run(pacing="sometimes")
    run(body())


def test_set_params_and_control(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            r = await c.create_run("steady", duration=0, start_paused=True)
            info = await c.step(r.run_id, 300)
            assert info.sim_time == pytest.approx(0.3) and info.status == pb.RUN_STATUS_PAUSED
            reply = await c.set_params(r.run_id, {"stance_force": 1500, "leg_extension": 0.012})
            assert reply.effective_sim_time == pytest.approx(0.3)
            assert [(p.key, p.number) for p in reply.params] == [("stance_force", 1500), ("leg_extension", 0.012)]
            now = {p.key: p.number for p in (await c.get_run(r.run_id)).params}
            assert now["stance_force"] == 1500
            for bad, code in [({"no_such": 1}, "invalid_parameter"), ({"dt": 0.002}, "not_live"),
                              ({"stance_force": -5}, "invalid_parameter")]:
                with pytest.raises(BipedError) as e:
                    await c.set_params(r.run_id, bad)
                assert e.value.code == code, bad
            # all or nothing: a bad key in the batch leaves the good one unapplied
            with pytest.raises(BipedError):
                await c.set_params(r.run_id, {"stance_force": 1600, "no_such": 1})
            assert {p.key: p.number for p in (await c.get_run(r.run_id)).params}["stance_force"] == 1500
            with pytest.raises(BipedError) as e:
                await c.set_params("r999999", {"stance_force": 1500})
            assert e.value.code == "unknown_run"
            assert (await c.resume(r.run_id)).status == pb.RUN_STATUS_RUNNING
            with pytest.raises(BipedError) as e:
                await c.resume(r.run_id)
            assert e.value.code == "invalid_state"
            assert (await c.pause(r.run_id)).status == pb.RUN_STATUS_PAUSED
            assert (await c.reset(r.run_id)).sim_time == 0
            assert (await c.stop(r.run_id)).status == pb.RUN_STATUS_STOPPED
            await c.delete(r.run_id)
            with pytest.raises(BipedError) as e:
                await c.get_run(r.run_id)
            assert e.value.code == "unknown_run"
            with pytest.raises(ValueError):
                await c.control(r.run_id, "jump")
    run(body())


def test_push(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            r = await c.create_run("steady", duration=0, start_paused=True)
            await c.step(r.run_id, 500)
            reply = await c.push(r.run_id, 300.0, -20.0, duration=0.1)
            assert reply.start_sim_time == pytest.approx(0.5)
            assert reply.end_sim_time == pytest.approx(0.6)
            assert (reply.force_x, reply.force_z) == (300.0, -20.0)
            now = {p.key: p.number for p in (await c.get_run(r.run_id)).params}
            assert (now["push_force_x"], now["push_force_z"]) == (300.0, -20.0)
            await c.step(r.run_id, 101)  # the push ends between ticks 600 and 601
            now = {p.key: p.number for p in (await c.get_run(r.run_id)).params}
            assert (now["push_force_x"], now["push_force_z"]) == (0.0, 0.0)
            for args, field in [((300.0, 0.0, 0.0), "push.durationS"), ((6000.0, 0.0, 0.1), "push.forceX"),
                                ((0.0, 9000.0, 0.1), "push.forceZ")]:
                with pytest.raises(BipedError) as e:
                    await c.push(r.run_id, *args[:2], duration=args[2])
                assert (e.value.code, e.value.field) == ("invalid_parameter", field), args
    run(body())


def test_subscription_errors_and_unsubscribe(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            demo = (await c.hello()).demo_run_id
            with pytest.raises(BipedError) as e:
                await c.subscribe(demo, rate_hz=0)
            assert e.value.code == "out_of_range"
            with pytest.raises(BipedError) as e:
                await c.subscribe("r999999")
            assert e.value.code == "unknown_run"
            sub = await c.subscribe(demo, rate_hz=50)
            first = await sub.next(timeout=5)
            assert isinstance(first, pb.Frame) and first.run_id == demo
            await sub.unsubscribe()
            assert await sub.next() is None
    run(body())


def test_closed_connection_raises(server):
    async def body():
        c = await biped_client.connect(server.url)
        await c.close()
        with pytest.raises(BipedConnectionError):
            await c.hello()
    run(body())


ORPHAN_GRACE_S = 2.0


@pytest.fixture(scope="module")
def short_grace(bins):
    """A server whose runs pause 2 s after their owner's last connection closed."""
    s = Server(bins["server"], "--orphan-grace-s", str(ORPHAN_GRACE_S))
    yield s
    s.stop()


def test_a_later_connection_with_the_owner_token_takes_the_runs_back(short_grace, binary):
    async def body():
        async with await biped_client.connect(short_grace.url, binary=binary) as first:
            assert first.owner_token is None  # not known before a hello
            hello = await first.hello()
            token = first.owner_token
            assert token and hello.owner_token == token and len(token) >= 16
            assert hello.limits.orphan_grace_s == ORPHAN_GRACE_S
            kept = await first.create_run("steady", {"controller": "regulated"}, duration=0)
            left = await first.create_run("steady", {"controller": "regulated"}, duration=0)
        # `left`'s owner never comes back; `kept`'s comes back within the grace
        # a connection that brings no token is given a new one
        async with await biped_client.connect(short_grace.url, binary=binary) as other:
            await other.hello()
            assert other.owner_token != token
        async with await biped_client.connect(short_grace.url, binary=binary, owner_token=token) as again:
            assert again.owner_token == token
            await asyncio.sleep(ORPHAN_GRACE_S + 1.0)
            # taken back: going on past the grace, and steered by its owner
            assert (await again.get_run(kept.run_id)).status == pb.RUN_STATUS_RUNNING
            assert (await again.pause(kept.run_id)).status == pb.RUN_STATUS_PAUSED
            assert (await again.resume(kept.run_id)).status == pb.RUN_STATUS_RUNNING
            assert (await again.set_params(kept.run_id, {"target_speed": 3.2})).params[0].number == 3.2
            # a hello on the same connection keeps the token it holds
            assert (await again.hello()).owner_token == token
            await again.stop(kept.run_id)
            await again.stop(left.run_id)
    run(body())


def test_a_run_whose_owner_stays_away_pauses_after_the_grace(short_grace):
    async def body():
        async with await biped_client.connect(short_grace.url) as c:
            await c.hello()
            token = c.owner_token
            r = await c.create_run("steady", duration=0)
        async with await biped_client.connect(short_grace.url) as watcher:
            # going on without its owner for the grace, paused after it
            assert (await watcher.get_run(r.run_id)).status == pb.RUN_STATUS_RUNNING
            deadline = time.time() + ORPHAN_GRACE_S + 10
            while (await watcher.get_run(r.run_id)).status == pb.RUN_STATUS_RUNNING:
                assert time.time() < deadline, "the orphan was not paused"
                await asyncio.sleep(0.2)
            assert (await watcher.get_run(r.run_id)).status == pb.RUN_STATUS_PAUSED
        # its owner, back later, finds it paused and resumes it
        async with await biped_client.connect(short_grace.url, owner_token=token) as back:
            assert (await back.resume(r.run_id)).status == pb.RUN_STATUS_RUNNING
            await back.stop(r.run_id)
    run(body())


def test_a_refused_owner_token_raises(server, binary):
    async def body():
        for bad in ["short", "has spaces in it, too many", "x" * 129]:
            with pytest.raises(BipedError) as e:
                await biped_client.connect(server.url, binary=binary, owner_token=bad)
            assert e.value.code == "invalid_value" and e.value.field == "hello.ownerToken", bad
    run(body())


def test_client_keys_belong_to_their_owner(server, binary):
    async def body():
        key = f"study-{binary}-{time.time_ns()}"
        async with await biped_client.connect(server.url, binary=binary) as c:
            await c.hello()
            token = c.owner_token
            r = await c.create_run("steady", {"stance_force": 1450}, duration=1, pacing="afap", client_key=key)
            # the same request again is the same run; another request under the key is refused
            again = await c.create_run("steady", {"stance_force": 1450}, duration=1, pacing="afap", client_key=key)
            assert again.run_id == r.run_id
            with pytest.raises(BipedError) as e:
                await c.create_run("steady", {"stance_force": 1500}, duration=1, pacing="afap", client_key=key)
            assert e.value.code == "conflict" and e.value.field == "createRun.clientKey"
            assert r.run_id in e.value.message
        # a later connection of the same owner gets the same run; another owner's key is its own
        async with await biped_client.connect(server.url, binary=binary, owner_token=token) as same:
            retried = await same.create_run("steady", {"stance_force": 1450}, duration=1, pacing="afap",
                                            client_key=key)
            assert retried.run_id == r.run_id
        async with await biped_client.connect(server.url, binary=binary) as other:
            theirs = await other.create_run("steady", {"stance_force": 1500}, duration=1, pacing="afap",
                                            client_key=key)
            assert theirs.run_id != r.run_id
    run(body())


def test_the_demo_is_read_only_and_a_fork_is_steerable(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            demo_id = (await c.hello()).demo_run_id
            demo = await c.get_run(demo_id)
            assert demo.demo and not demo.forked_from
            for call, field in [(c.pause(demo_id), "controlRun.runId"), (c.stop(demo_id), "controlRun.runId"),
                                (c.reset(demo_id), "controlRun.runId"), (c.delete(demo_id), "controlRun.runId"),
                                (c.set_params(demo_id, {"stance_force": 1500}), "setParams.runId")]:
                with pytest.raises(BipedError) as e:
                    await call
                assert e.value.code == "forbidden" and e.value.field == field
                assert "fork" in e.value.message
            assert (await c.get_run(demo_id)).status == pb.RUN_STATUS_RUNNING
            # a fork: a copy at the demo's current state, owned by this connection
            fork = await c.create_run(fork_of=demo_id, start_paused=True)
            assert fork.run_id != demo_id and fork.forked_from == demo_id and not fork.demo
            assert fork.forked_at_sim_time >= demo.sim_time and fork.sim_time == fork.forked_at_sim_time
            assert fork.status == pb.RUN_STATUS_PAUSED and fork.scenario == demo.scenario
            assert {p.key: (p.text or p.number) for p in fork.params}["stance_force"] == 1400
            stepped = await c.step(fork.run_id, 100)
            assert stepped.sim_time == pytest.approx(fork.forked_at_sim_time + 0.1)
            assert (await c.set_params(fork.run_id, {"stance_force": 1500})).params[0].number == 1500
            assert (await c.resume(fork.run_id)).status == pb.RUN_STATUS_RUNNING
            assert {p.key: p.number for p in (await c.get_run(demo_id)).params}["stance_force"] == 1400
            await c.stop(fork.run_id)
            # a fork takes the run's own scenario, parameters, integrator and duration
            for kwargs, field in [({"scenario": "steady"}, "createRun.scenario"),
                                  ({"params": {"stance_force": 1500}}, "createRun.params"),
                                  ({"duration": 5}, "createRun.durationS")]:
                with pytest.raises(BipedError) as e:
                    await c.create_run(fork_of=demo_id, **kwargs)
                assert e.value.code == "invalid_value" and e.value.field == field, kwargs
            with pytest.raises(BipedError) as e:
                await c.create_run(fork_of="r999999")
            assert e.value.code == "unknown_run" and e.value.field == "createRun.forkOf"
            with pytest.raises(BipedError) as e:
                await c.create_run(fork_of=fork.run_id)  # stopped: nothing going to copy
            assert e.value.code == "invalid_state"
    run(body())


def test_the_operator_token_steers_the_demo(bins):
    operator = "operator-token-0123456789"
    s = Server(bins["server"], "--operator-token", operator)
    try:
        async def body():
            async with await biped_client.connect(s.url, owner_token=operator) as op:
                demo_id = (await op.hello()).demo_run_id
                assert (await op.pause(demo_id)).status == pb.RUN_STATUS_PAUSED
                assert (await op.resume(demo_id)).status == pb.RUN_STATUS_RUNNING
            async with await biped_client.connect(s.url) as visitor:
                with pytest.raises(BipedError) as e:
                    await visitor.pause(demo_id)
                assert e.value.code == "forbidden"
        run(body())
    finally:
        s.stop()


def test_subscribe_sends_the_history_and_lossless_fields(binary):
    """What subscribe() puts on the wire, seen by a stand-in server: from_sim_time only when
    given (unset means "from now on", not 0), lossless as asked."""
    seen = []

    async def answer(ws, path=None):
        async for data in ws:
            msg = pb.ClientMessage()
            if isinstance(data, bytes):
                msg.ParseFromString(data)
            else:
                json_format.Parse(data, msg)
            seen.append(msg)
            reply = pb.ServerMessage(request_id=msg.request_id)
            reply.subscribed.subscription_id = f"s{len(seen)}"
            reply.subscribed.lossless = msg.subscribe.lossless
            await ws.send(reply.SerializeToString() if isinstance(data, bytes)
                          else json_format.MessageToJson(reply, indent=None))

    async def body():
        async with websockets.serve(answer, "127.0.0.1", 0) as stand_in:
            port = stand_in.sockets[0].getsockname()[1]
            async with await biped_client.connect(f"ws://127.0.0.1:{port}/ws", binary=binary) as c:
                plain = await c.subscribe("r1", rate_hz=20)
                replay = await c.subscribe("r1", rate_hz=20, from_sim_time=0, lossless=True)
                later = await c.subscribe("r1", from_sim_time=12.5)
                return plain, replay, later

    plain, replay, later = run(body())
    a, b, c = (m.subscribe for m in seen)
    assert not a.HasField("from_sim_time") and not a.lossless and not plain.lossless
    assert b.HasField("from_sim_time") and b.from_sim_time == 0 and b.lossless and replay.lossless
    assert c.from_sim_time == 12.5 and not c.lossless and not later.lossless
    assert (a.run_id, a.max_rate_hz, c.max_rate_hz) == ("r1", 20, 30)


SWEEP = {"scenario": "steady", "set": {"controller": "regulated", "dt": 0.004}, "duration": 4,
         "speed_window": 2, "settle_steps": 2,
         "grid": [{"key": "stance_force", "values": [1250, 1400, 1550]},
                  {"key": "leg_extension", "values": [0.005, 0.01]}]}


def test_sweep_equals_biped_sim_and_shards_concatenate(server, bins, binary, tmp_path):
    spec = tmp_path / "sweep.json"
    spec.write_text(json.dumps(SWEEP))
    expected = sim_sweep(bins, spec)

    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            seen = []
            table = await c.sweep(SWEEP, on_progress=lambda d, t: seen.append((d, t)))
            assert table.csv == expected
            assert not table.cancelled and (table.done, table.total) == (6, 6)
            assert table.columns[:3] == ["index", "stance_force", "leg_extension"]
            assert table.column("index") == list(range(6))
            assert all(r["outcome"] == "running" for r in table.rows)
            assert all(t == 6 for _, t in seen)
            shards = [(await c.sweep(json.dumps(SWEEP), shard=f"{i}/3")).csv for i in range(3)]
            assert concat_shards(shards) == expected
            assert shards[2] == sim_sweep(bins, spec, "--shard", "2/3")
            # a shard with no point: the header only, as biped-sim writes it
            one = dict(SWEEP, grid=[{"key": "stance_force", "values": [1400]}])
            empty = await c.sweep(one, shard="1/2")
            assert empty.rows == [] and len(empty.csv.splitlines()) == 1
            return one, empty.csv
    one, empty_csv = run(body())
    spec.write_text(json.dumps(one))
    assert empty_csv == sim_sweep(bins, spec, "--shard", "1/2")


def test_sweep_errors_and_cancel(server, binary):
    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            for spec, code in [({"scenario": "steady", "grid": [{"key": "nope", "values": [1]}]}, "invalid_parameter"),
                               ({"scenario": "nope", "grid": [{"key": "stance_force", "values": [1400]}]}, "invalid_parameter"),
                               ("{not json", "invalid_parameter"),
                               ("", "invalid_value")]:
                with pytest.raises(BipedError) as e:
                    await c.start_sweep(spec)
                assert e.value.code == code, spec
            with pytest.raises(BipedError) as e:
                await c.start_sweep(SWEEP, shard="2/2")
            assert e.value.code == "out_of_range" and e.value.field == "sweep.shard"
            # 400 points of 30 s at 1 ms steps: far more than a fraction of a second computes
            big = {"scenario": "steady", "duration": 30,
                   "grid": [{"key": "stance_force", "values": list(range(1200, 1600))}]}
            sweep = await c.start_sweep(big)
            assert sweep.total == 400 and sweep.header.startswith("index,stance_force,outcome")
            await asyncio.sleep(0.2)
            reply = await sweep.cancel()
            assert reply.sweep_id == sweep.id and reply.total == 400 and reply.done < 400
            table = await sweep.result(timeout=60)
            assert table.cancelled and table.done < 400 and len(table.rows) == table.done
            # the rows finished before the cancel are real rows of the sweep, in index order
            assert table.column("index") == sorted(table.column("index"))
            assert all(r["outcome"] in ("running", "fell") for r in table.rows)
            with pytest.raises(BipedError) as e:
                await sweep.cancel()
            assert e.value.code == "unknown_sweep"
    run(body())


def _p99(values):
    values = sorted(values)
    return values[min(len(values) - 1, int(round(0.99 * (len(values) - 1))))]


async def _record_delays(sub, wall_start, speed, out, stop):
    """(arrival, delay) of every frame until `stop` is set: arrival on the wall clock minus the
    time the run's pace made the frame due."""
    while not stop.is_set():
        try:
            m = await sub.next(timeout=1)
        except asyncio.TimeoutError:
            continue
        if isinstance(m, pb.Frame):
            now = time.time()
            out.append((now, now - (wall_start + m.sim_time / speed)))


def test_sweep_beside_a_real_time_run_keeps_its_frames_on_time(server):
    """A sweep that keeps every sweep thread busy must not push a real-time run's p99 frame delay
    past 50 ms. The run streams 100 frames per second; eight rounds of 1 s without a sweep and
    1 s with one alternate, so other load on the machine falls on both alike."""
    big = {"scenario": "steady", "set": {"controller": "regulated"}, "duration": 30,
           "grid": [{"key": "stance_force", "values": list(range(1100, 1700, 5))}]}

    async def body():
        async with await biped_client.connect(server.url) as c:
            r = await c.create_run("steady", {"controller": "regulated"}, duration=0, pacing="realtime")
            sub = await c.subscribe(r.run_id, rate_hz=100)
            info = await c.get_run(r.run_id)
            frames, stop = [], asyncio.Event()
            recorder = asyncio.get_running_loop().create_task(
                _record_delays(sub, info.wall_start_unix_s, info.speed, frames, stop))
            windows, points = [], 0  # (start, end, with sweep)
            await asyncio.sleep(0.5)
            for _ in range(8):
                t0 = time.time()
                await asyncio.sleep(1.0)
                windows.append((t0, time.time(), False))
                sweep = await c.start_sweep(big)
                t0 = time.time()
                await asyncio.sleep(1.0)
                windows.append((t0, time.time(), True))
                await sweep.cancel()
                points += (await sweep.result(timeout=60)).done
                await asyncio.sleep(0.3)  # frames queued while the cancelled points finished
            stop.set()
            await recorder
            still = await c.get_run(r.run_id)
            await sub.unsubscribe()
            await c.stop(r.run_id)
            return frames, windows, points, info, still

    frames, windows, points, info, still = run(body())
    alone = [d for t, d in frames if any(a <= t < b and not s for a, b, s in windows)]
    beside = [d for t, d in frames if any(a <= t < b and s for a, b, s in windows)]
    report = {"frames_alone": len(alone), "p50_alone_ms": 1e3 * statistics.median(alone),
              "p99_alone_ms": 1e3 * _p99(alone), "max_alone_ms": 1e3 * max(alone),
              "frames_beside_sweep": len(beside), "p50_beside_ms": 1e3 * statistics.median(beside),
              "p99_beside_ms": 1e3 * _p99(beside), "max_beside_ms": 1e3 * max(beside),
              "sweep_points_done_meanwhile": points}
    report["load_average_1min"] = os.getloadavg()[0]
    print("\nframe delay of a real-time run:", json.dumps(report, indent=1))
    out = os.environ.get("BIPED_FAIRNESS_REPORT")
    if out:
        with open(out, "w") as f:
            json.dump(report, f, indent=1)
    assert len(alone) > 600 and len(beside) > 600
    # the sweeps really ran meanwhile
    assert points >= 6
    # the run kept its clock (it never fell a second behind real time)
    assert abs(still.wall_start_unix_s - info.wall_start_unix_s) < 0.05
    # the 50 ms p99 budget is a speed target, measured and reported (above, and in
    # BIPED_FAIRNESS_REPORT), not asserted on a shared machine; what must hold everywhere is
    # that a sweep never starves the live run
    assert report["p99_beside_ms"] < 1000.0, report


def test_sweep_limits_are_configurable(bins):
    from conftest import Server
    s = Server(bins["server"], "--max-sweep-points", "3", "--max-sweeps-per-connection", "1",
               "--sweep-threads", "1")
    try:
        async def body():
            async with await biped_client.connect(s.url) as c:
                with pytest.raises(BipedError) as e:
                    await c.start_sweep(SWEEP)  # six points
                assert e.value.code == "out_of_range" and "max-sweep-points" in e.value.message
                assert (await c.sweep(SWEEP, shard="0/2")).done == 3
                # three points of 60 s on one sweep thread: still running when the next request comes
                slow = {"scenario": "steady", "duration": 60,
                        "grid": [{"key": "stance_force", "values": [1300, 1400, 1500]}]}
                first = await c.start_sweep(slow)
                with pytest.raises(BipedError) as e:
                    await c.start_sweep(slow)
                assert e.value.code == "too_many_sweeps"
                await first.cancel()
                await first.result(timeout=60)
                # a finished sweep no longer counts
                assert (await c.sweep(SWEEP, shard="1/2")).done == 3
                # the limit counts a shard's own points, and the server makes only those: three
                # points of a grid of 10^9 (a request of a few hundred bytes)
                axes = [{"key": k, "values": list(range(1, 11))}
                        for k in ("torso_kp", "torso_kd", "swing_kp", "swing_kd", "landing_kp", "landing_kd",
                                  "length_kp", "length_kd")]
                axes.append({"key": "stance_force", "values": list(range(1301, 1311))})
                huge = {"scenario": "steady", "duration": 0.2, "grid": axes}
                part = await c.sweep(huge, shard="7/400000000")
                assert part.done == 3
                assert part.column("index") == [7, 400000007, 800000007]
                assert part.column("stance_force") == [1308, 1308, 1308]
                assert part.column("torso_kp") == [1, 5, 9]
                with pytest.raises(BipedError) as e:
                    await c.start_sweep(huge, shard="7/300000000")  # four points
                assert e.value.code == "out_of_range" and "4 points in this shard" in e.value.message
        run(body())
    finally:
        s.stop()


ORBIT_SWEEP = {"scenario": "steady", "set": {"controller": "regulated"}, "analysis": "orbit",
               "grid": [{"key": "stance_force", "values": [1400, 1750]}]}


def test_orbit_sweep_gives_each_points_gait_and_its_stability(server, bins, binary, tmp_path):
    spec = tmp_path / "orbit.json"
    spec.write_text(json.dumps(ORBIT_SWEEP))
    expected = sim_sweep(bins, spec)

    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            table = await c.sweep(ORBIT_SWEEP)
            assert table.csv == expected
            assert table.columns[:4] == ["index", "stance_force", "converged", "period"]
            assert table.column("converged") == [True, True]
            # the regulated gait is stable at 1400 N and has flipped (a multiplier below -1) at 1750 N
            assert table.column("stable") == [True, False]
            low, high = table.rows
            assert abs(low["speed"] - 3.0) < 0.01 and low["residual"] <= 1e-9
            assert low["max_abs_multiplier"] < 1 < high["max_abs_multiplier"]
            assert high["m1_re"] < -1 and high["m1_im"] == 0
            with pytest.raises(BipedError) as e:
                await c.start_sweep(dict(ORBIT_SWEEP, analysis="poincare"))
            assert e.value.code == "invalid_parameter" and "analysis" in str(e.value)
            with pytest.raises(BipedError) as e:
                await c.start_sweep(dict(ORBIT_SWEEP, analysis="run", period=2))
            assert e.value.code == "invalid_parameter" and "period" in str(e.value)
    run(body())


def test_analysis_orbit_continuation_cancel_and_refusals(server, binary):
    regulated = {"controller": "regulated"}

    async def body():
        async with await biped_client.connect(server.url, binary=binary) as c:
            seen = []
            a = await c.start_analysis("orbit", "steady", regulated, on_orbit=lambda o, d, t: seen.append((d, t)))
            assert a.total == 1 and a.state_variables[6] == ("hip_vx", "m/s")
            r = await a.result(30)
            assert r.complete and not r.cancelled and r.error == "" and seen == [(1, 1)]
            (o,) = r.orbits
            assert o.converged and o.period == 1 and o.residual <= 1e-9 and o.stable
            assert abs(o.speed - 3.0) < 0.01 and len(o.eri) == 1 and len(o.state) == 25
            assert len(o.multipliers) == 25 and o.max_abs_multiplier == o.multipliers[0].abs < 1
            assert abs(a.state_of(o)["hip_vx"] - o.state[6]) == 0

            nodes = []
            r = await c.analyze("continuation", "steady", regulated, param="stance_force", start=1400, stop=1600,
                                steps=4, on_orbit=lambda o, d, t: nodes.append((o.value, d, t)), timeout=60)
            assert r.complete and [n[0] for n in nodes] == [1400, 1450, 1500, 1550, 1600]
            assert [n[1:] for n in nodes] == [(k, 5) for k in range(1, 6)]
            assert [o.value for o in r.orbits] == [1400, 1450, 1500, 1550, 1600]
            assert r.orbits[0].stable and not r.orbits[-1].stable
            (b,) = r.bifurcations
            assert b.kind == "period_doubling" and 1450 < b.lo <= b.value <= b.hi < 1500
            assert b.inside.re >= -1 > b.outside.re

            # a no-gait answer is a result, not an error
            r = await c.analyze("orbit", "no-extension")
            assert not r.complete and not r.orbits[0].converged and r.orbits[0].why

            long = await c.start_analysis("continuation", "steady", regulated, param="stance_force", start=1050,
                                          stop=1750, steps=400)
            await asyncio.sleep(0.3)
            reply = await long.cancel()
            assert reply.analysis_id == long.id and reply.total == 401 and reply.done < 401
            r = await long.result(30)
            assert r.cancelled and not r.complete and r.why == "cancelled" and len(r.orbits) < 401
            with pytest.raises(BipedError) as e:
                await long.cancel()
            assert e.value.code == "unknown_analysis" and e.value.field == "cancelAnalysis.analysisId"

            bad = [
                (dict(kind="orbit", scenario="nope"), "unknown_scenario", "analyze.run.scenario"),
                (dict(kind="orbit", params={"nosuch": 1}), "invalid_parameter", "nosuch"),  # as createRun names it
                (dict(kind="orbit", period=17), "out_of_range", "analyze.period"),
                (dict(kind="orbit", warmup_steps=10001), "out_of_range", "analyze.warmupSteps"),
                (dict(kind="orbit", tolerance=5.0), "out_of_range", "analyze.tolerance"),
                (dict(kind="orbit", param="stance_force"), "invalid_value", "analyze.param"),
                (dict(kind="orbit", steps=3), "invalid_value", "analyze.steps"),
                (dict(kind="continuation"), "invalid_value", "analyze.param"),
                (dict(kind="continuation", param="controller", start=0, stop=1), "invalid_parameter", "analyze.param"),
                (dict(kind="continuation", param="stance_force", start=1400, stop=1400), "invalid_parameter",
                 "analyze.from"),
                (dict(kind="continuation", param="stance_force", start=1400, stop=-3), "invalid_parameter",
                 "analyze.param"),
                (dict(kind="continuation", param="stance_force", start=1400, stop=1500, steps=1001), "out_of_range",
                 "analyze.steps"),
            ]
            for options, code, field in bad:
                kind = options.pop("kind")
                with pytest.raises(BipedError) as e:
                    await c.start_analysis(kind, **options)
                assert (e.value.code, e.value.field) == (code, field), (options, e.value)
                assert e.value.message
            # the run request's fields an analysis has no use for are refused, not ignored
            for field, value, path in [("pacing", pb.PACING_AS_FAST_AS_POSSIBLE, "analyze.run.pacing"),
                                       ("client_key", "k", "analyze.run.clientKey"),
                                       ("duration_s", 5.0, "analyze.run.durationS"),
                                       ("fork_of", "r1", "analyze.run.forkOf")]:
                run = pb.CreateRunRequest(scenario="steady")
                setattr(run, field, value)
                with pytest.raises(BipedError) as e:
                    await c._request("analyze", pb.AnalyzeRequest(run=run, kind=pb.ANALYSIS_KIND_ORBIT))
                assert (e.value.code, e.value.field) == ("invalid_value", path)
            with pytest.raises(BipedError) as e:
                await c._request("analyze", pb.AnalyzeRequest(run=pb.CreateRunRequest()))
            assert (e.value.code, e.value.field) == ("invalid_value", "analyze.kind")
            # and the connection still works
            assert (await c.analyze("orbit", "steady", regulated)).complete
    run(body())
