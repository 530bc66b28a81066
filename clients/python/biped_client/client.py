"""The connection, its requests, and the streams a run or a sweep sends back.

One task reads the WebSocket and hands each message to whoever waits for it: a reply to the
request with its request id, a frame or event to its subscription, sweep progress and results
to their sweep. Requests may be issued concurrently from several tasks.
"""
import asyncio
import collections
import csv
import io
import itertools
import json
import math
import urllib.parse

import websockets
from google.protobuf import json_format

from ._proto import pb

_PACING = {
    "realtime": pb.PACING_REALTIME,
    "multiple": pb.PACING_MULTIPLE,
    "afap": pb.PACING_AS_FAST_AS_POSSIBLE,
}
_ACTIONS = {
    "pause": pb.CONTROL_ACTION_PAUSE,
    "resume": pb.CONTROL_ACTION_RESUME,
    "step": pb.CONTROL_ACTION_STEP,
    "reset": pb.CONTROL_ACTION_RESET,
    "stop": pb.CONTROL_ACTION_STOP,
    "delete": pb.CONTROL_ACTION_DELETE,
}
_END_EVENTS = {pb.EVENT_TYPE_FINISHED, pb.EVENT_TYPE_FALL, pb.EVENT_TYPE_STOPPED,
               pb.EVENT_TYPE_DELETED}
_ENDED = {pb.RUN_STATUS_FINISHED, pb.RUN_STATUS_FALLEN, pb.RUN_STATUS_STOPPED,
          pb.RUN_STATUS_INTERRUPTED}
# stream messages kept per subscription before the oldest are dropped (a reader that stopped)
_MAX_QUEUED = 100_000


class BipedError(Exception):
    """The server refused a request: `code` (docs/protocol.md), `field`, `message`."""

    def __init__(self, code, message, field=""):
        super().__init__(f"{code}: {message}" + (f" [field {field}]" if field else ""))
        self.code = code
        self.message = message
        self.field = field


class BipedConnectionError(Exception):
    """The server cannot be reached, the connection closed, or no reply came in time."""


def _param(key, value):
    p = pb.ParamValue(key=key)
    if isinstance(value, str):
        p.text = value
    else:
        p.number = float(value)
    return p


class Subscription:
    """Frames and events of one run, in the order they happened. Iterating ends after the run
    ends (finished, fell, stopped, deleted); `frames` and `events` collect what was read."""

    def __init__(self, client, reply):
        self._client = client
        self.id = reply.subscription_id
        self.run = reply.run
        self.frame_interval_s = reply.frame_interval_s
        self.lossless = reply.lossless
        self._queue = collections.deque()
        self._wake = asyncio.Event()
        self.ended_by = None  # the Event that ended the run, once seen
        self.closed = False

    def _push(self, msg):
        if len(self._queue) >= _MAX_QUEUED:
            self._queue.popleft()
        self._queue.append(msg)
        self._wake.set()

    def _close(self):
        self.closed = True
        self._wake.set()

    async def next(self, timeout=None):
        """The next Frame or Event message, or None once the stream is over. Raises
        asyncio.TimeoutError after `timeout` seconds."""
        while not self._queue:
            if self.closed or self.ended_by is not None:
                return None
            self._wake.clear()
            if timeout is None:
                await self._wake.wait()
            else:
                await asyncio.wait_for(self._wake.wait(), timeout)
        msg = self._queue.popleft()
        if msg.HasField("event") and msg.event.type in _END_EVENTS:
            self.ended_by = msg.event
        return msg.frame if msg.HasField("frame") else msg.event

    def __aiter__(self):
        return self

    async def __anext__(self):
        item = await self.next()
        if item is None:
            raise StopAsyncIteration
        return item

    async def unsubscribe(self):
        """Ends the stream: what was queued and not read is dropped."""
        if not self.closed:
            self.closed = True
            self._queue.clear()
            self._client._subs.pop(self.id, None)
            if not self._client.closed:
                await self._client._request("unsubscribe", pb.UnsubscribeRequest(subscription_id=self.id))

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        try:
            await self.unsubscribe()
        except (BipedError, BipedConnectionError):
            pass


class SweepTable:
    """A sweep's results: the CSV exactly as the server (and biped-sim) wrote it, and its rows
    as dicts with numbers converted, true/false as booleans (empty cells are None)."""

    def __init__(self, result):
        self.result = result
        self.csv = result.table_csv
        self.cancelled = result.cancelled
        self.done = result.done
        self.total = result.total
        self.wall_s = result.wall_s
        self.rows = []
        reader = csv.DictReader(io.StringIO(self.csv))
        self.columns = reader.fieldnames or []
        for row in reader:
            self.rows.append({k: _cell(v) for k, v in row.items()})

    def column(self, name):
        return [r[name] for r in self.rows]


def _cell(text):
    if text == "":
        return None
    if text in ("true", "false"):  # an orbit sweep's converged and stable
        return text == "true"
    try:
        v = float(text)
    except ValueError:
        return text
    return int(v) if v.is_integer() and "." not in text and "e" not in text.lower() else v


class Sweep:
    """A sweep running on the server. `progress` holds (done, total) as it moves."""

    def __init__(self, client, started):
        self._client = client
        self.id = started.sweep_id
        self.total = started.total
        self.header = started.header
        self.progress = (0, started.total)
        self._done = asyncio.get_running_loop().create_future()
        self._on_progress = None

    def _push(self, msg):
        if msg.HasField("sweep_progress"):
            self.progress = (msg.sweep_progress.done, msg.sweep_progress.total)
            if self._on_progress:
                self._on_progress(*self.progress)
        elif msg.HasField("sweep_result") and not self._done.done():
            self.progress = (msg.sweep_result.done, msg.sweep_result.total)
            self._done.set_result(SweepTable(msg.sweep_result))
            self._client._sweeps.pop(self.id, None)

    def _fail(self, exc):
        if not self._done.done():
            self._done.set_exception(exc)

    async def result(self, timeout=None):
        """The SweepTable once every point is done (or the sweep was cancelled)."""
        return await asyncio.wait_for(asyncio.shield(self._done), timeout)

    async def cancel(self):
        """Asks the server to stop; result() then gives the rows finished so far. Returns the
        CancelSweepReply (points done and total at the cancel)."""
        reply = await self._client._request("cancel_sweep", pb.CancelSweepRequest(sweep_id=self.id))
        return reply.sweep_cancelled


class Analysis:
    """A gait analysis running on the server (docs/stability.md). `orbits` holds the orbits
    found so far (AnalysisProgress.orbit, OrbitInfo), `progress` (done, total); `state_variables`
    names the entries of each orbit's `state`."""

    def __init__(self, client, started):
        self._client = client
        self.id = started.analysis_id
        self.total = started.total
        self.state_variables = [(v.name, v.unit) for v in started.state_variables]
        self.progress = (0, started.total)
        self.orbits = []
        self._done = asyncio.get_running_loop().create_future()
        self._on_orbit = None

    def _push(self, msg):
        if msg.HasField("analysis_progress"):
            p = msg.analysis_progress
            self.progress = (p.done, p.total)
            self.orbits.append(p.orbit)
            if self._on_orbit:
                self._on_orbit(p.orbit, p.done, p.total)
        elif msg.HasField("analysis_result") and not self._done.done():
            self._done.set_result(msg.analysis_result)
            self._client._sweeps.pop(self.id, None)

    def _fail(self, exc):
        if not self._done.done():
            self._done.set_exception(exc)

    def state_of(self, orbit):
        """An orbit's fixed point as {name: value} (units in `state_variables`)."""
        return {name: v for (name, _), v in zip(self.state_variables, orbit.state)}

    async def result(self, timeout=None):
        """The AnalysisResult: orbits, bifurcations, complete and why, cancelled, wall_s."""
        return await asyncio.wait_for(asyncio.shield(self._done), timeout)

    async def cancel(self):
        """Asks the server to stop at its next Newton iteration; result() then gives the orbits
        found so far. Returns the CancelAnalysisReply."""
        reply = await self._client._request("cancel_analysis", pb.CancelAnalysisRequest(analysis_id=self.id))
        return reply.analysis_cancelled


class Client:
    """One connection. `owner_token` is the token this connection's runs belong to, known after
    hello() (connect() with `owner_token` says hello at once): present it in a later connection
    to take the runs back."""

    def __init__(self, ws, url, token, binary, timeout):
        self._ws = ws
        self.url = url
        self._token = token
        self.owner_token = None
        self.binary = binary
        self.timeout = timeout
        self._ids = itertools.count(1)
        self._pending = {}
        self._subs = {}
        self._sweeps = {}
        self._early = collections.defaultdict(list)  # stream messages before their reply
        self.closed = False
        self.close_reason = None
        self._reader = asyncio.get_running_loop().create_task(self._read_loop())

    # ---- plumbing ----

    def _encode(self, msg):
        if self.binary:
            return msg.SerializeToString()
        return json_format.MessageToJson(msg, indent=None)

    def _decode(self, data):
        msg = pb.ServerMessage()
        if isinstance(data, bytes):
            msg.ParseFromString(data)
        else:
            json_format.Parse(data, msg, ignore_unknown_fields=True)
        return msg

    async def _read_loop(self):
        try:
            async for data in self._ws:
                msg = self._decode(data)
                self._dispatch(msg)
        except websockets.ConnectionClosed as e:
            self.close_reason = f"{e.code} {e.reason}".strip()
        except Exception as e:  # an undecodable message ends the connection
            self.close_reason = repr(e)
        finally:
            self.closed = True
            err = BipedConnectionError(f"connection to {self.url} closed ({self.close_reason})")
            for fut in self._pending.values():
                if not fut.done():
                    fut.set_exception(err)
            self._pending.clear()
            for sub in list(self._subs.values()):
                sub._close()
            for sweep in list(self._sweeps.values()):
                sweep._fail(err)

    def _dispatch(self, msg):
        kind = msg.WhichOneof("body")
        if msg.request_id and msg.request_id in self._pending:
            fut = self._pending.pop(msg.request_id)
            if not fut.done():
                fut.set_result(msg)
            return
        if kind in ("frame", "event"):
            key = getattr(msg, kind).subscription_id
            target = self._subs.get(key)
        elif kind in ("sweep_progress", "sweep_result"):
            key = getattr(msg, kind).sweep_id
            target = self._sweeps.get(key)
        elif kind in ("analysis_progress", "analysis_result"):
            key = getattr(msg, kind).analysis_id
            target = self._sweeps.get(key)
        else:
            return
        if target is None:
            self._early[key].append(msg)
        else:
            target._push(msg)

    def _adopt(self, key, target):
        for msg in self._early.pop(key, []):
            target._push(msg)

    async def _request(self, field, body):
        if self.closed:
            raise BipedConnectionError(f"connection to {self.url} is closed ({self.close_reason})")
        rid = str(next(self._ids))
        msg = pb.ClientMessage(request_id=rid)
        getattr(msg, field).CopyFrom(body)
        fut = asyncio.get_running_loop().create_future()
        self._pending[rid] = fut
        try:
            await self._ws.send(self._encode(msg))
        except websockets.ConnectionClosed as e:
            self._pending.pop(rid, None)
            raise BipedConnectionError(f"connection to {self.url} closed ({e.code} {e.reason})") from e
        try:
            reply = await asyncio.wait_for(fut, self.timeout)
        except asyncio.TimeoutError:
            self._pending.pop(rid, None)
            raise BipedConnectionError(f"no reply to {field} within {self.timeout} s") from None
        if reply.HasField("error"):
            raise BipedError(reply.error.code, reply.error.message, reply.error.field)
        return reply

    # ---- requests ----

    async def hello(self, client_name="biped_client", owner_token=None):
        """The server's HelloReply. `owner_token` (else the one this client already holds)
        takes that owner's runs back; without one the server gives the connection its own.
        Either way the reply's token is kept in `self.owner_token`."""
        token = owner_token if owner_token is not None else (self.owner_token or "")
        reply = (await self._request("hello", pb.HelloRequest(client_name=client_name, owner_token=token))).hello
        self.owner_token = reply.owner_token or None
        return reply

    async def list_runs(self):
        return list((await self._request("list_runs", pb.ListRunsRequest())).runs.runs)

    async def get_run(self, run_id):
        return (await self._request("get_run", pb.GetRunRequest(run_id=run_id))).run.run

    async def create_run(self, scenario=None, params=None, *, duration=None, pacing="realtime",
                         speed=None, integrator="", client_key="", start_paused=False, fork_of=None):
        """Creates a run; `params` maps keys to numbers or text ("controller": "regulated").
        `scenario` None (or "") is the server's default, "steady". `pacing` is "realtime",
        "afap", or "multiple" with `speed` (a number alone means "multiple" at that speed).
        `fork_of` names a going run to copy at its current state (the way to steer the demo);
        a fork takes its scenario, parameters, integrator and duration from that run, so those
        stay unset. The run belongs to this connection's owner token and outlives the connection
        by the server's orphan grace (Limits.orphan_grace_s); `client_key` is per owner."""
        req = pb.CreateRunRequest(scenario=scenario or "", integrator=integrator, client_key=client_key,
                                  start_paused=start_paused, fork_of=fork_of or "")
        for k, v in (params or {}).items():
            req.params.append(_param(k, v))
        if duration is not None:
            req.duration_s = float(duration)
        if isinstance(pacing, (int, float)) and not isinstance(pacing, bool):
            speed, pacing = float(pacing), "multiple"
        if pacing not in _PACING:
            raise ValueError(f"pacing must be one of {sorted(_PACING)} or a number, got {pacing!r}")
        req.pacing = _PACING[pacing]
        if speed is not None:
            req.speed = float(speed)
        return (await self._request("create_run", req)).run_created.run

    async def set_params(self, run_id, params):
        """Changes live parameters together (or none); returns the SetParamsReply, whose
        effective_sim_time says when they took effect."""
        req = pb.SetParamsRequest(run_id=run_id)
        for k, v in params.items():
            req.params.append(_param(k, v))
        return (await self._request("set_params", req)).params_set

    async def push(self, run_id, force_x, force_z=0.0, duration=0.1):
        """Pushes the run's torso at its CM with the force (force_x forward, force_z up, N) for
        `duration` s from its next tick; returns the PushReply (start_sim_time, end_sim_time).
        A push while another is on replaces it."""
        req = pb.PushRequest(run_id=run_id, force_x=force_x, force_z=force_z, duration_s=duration)
        return (await self._request("push", req)).pushed

    async def control(self, run_id, action, steps=0):
        if action not in _ACTIONS:
            raise ValueError(f"action must be one of {sorted(_ACTIONS)}, got {action!r}")
        req = pb.ControlRunRequest(run_id=run_id, action=_ACTIONS[action], steps=steps)
        return (await self._request("control_run", req)).controlled.run

    async def pause(self, run_id):
        return await self.control(run_id, "pause")

    async def resume(self, run_id):
        return await self.control(run_id, "resume")

    async def step(self, run_id, steps=1):
        return await self.control(run_id, "step", steps)

    async def reset(self, run_id):
        return await self.control(run_id, "reset")

    async def stop(self, run_id):
        return await self.control(run_id, "stop")

    async def delete(self, run_id):
        return await self.control(run_id, "delete")

    async def subscribe(self, run_id, rate_hz=30.0, from_sim_time=None, lossless=False):
        """A Subscription to the run's frames (at most rate_hz per second of wall time at the
        run's pace) and events. `from_sim_time` (s) replays the run's past from that time
        before the live stream (an EVENT_TYPE_HISTORY_END event marks the join); `lossless`
        asks for every frame at the rate (a real-time run that this reader falls behind says so
        with EVENT_TYPE_LOSSLESS_ENDED); `Subscription.lossless` is what the server granted."""
        req = pb.SubscribeRequest(run_id=run_id, max_rate_hz=rate_hz, lossless=lossless)
        if from_sim_time is not None:
            req.from_sim_time = float(from_sim_time)
        reply = (await self._request("subscribe", req)).subscribed
        sub = Subscription(self, reply)
        self._subs[sub.id] = sub
        self._adopt(sub.id, sub)
        return sub

    async def start_sweep(self, spec, shard="", on_progress=None):
        """Starts a sweep (a sweep file as a dict or JSON text, docs/sweeps.md) on the server's
        workers; returns a Sweep to wait on or cancel."""
        text = spec if isinstance(spec, str) else json.dumps(spec)
        started = (await self._request("sweep", pb.SweepRequest(spec_json=text, shard=shard))).sweep_started
        sweep = Sweep(self, started)
        sweep._on_progress = on_progress
        self._sweeps[sweep.id] = sweep
        self._adopt(sweep.id, sweep)
        return sweep

    async def start_analysis(self, kind="orbit", scenario=None, params=None, *, integrator="", period=1,
                             warmup_steps=None, tolerance=0.0, param="", start=0.0, stop=0.0, steps=0,
                             on_orbit=None):
        """Starts a gait analysis on the server's sweep threads: `kind` "orbit" (the periodic
        gait and its Floquet multipliers) or "continuation" (`param` from `start` to `stop` in
        `steps` intervals, with the bifurcations between them). `scenario`, `params` and
        `integrator` are those of create_run. `on_orbit(orbit, done, total)` is called as each
        orbit is found. Returns an Analysis to wait on or cancel."""
        kinds = {"orbit": pb.ANALYSIS_KIND_ORBIT, "continuation": pb.ANALYSIS_KIND_CONTINUATION}
        if kind not in kinds:
            raise ValueError(f"kind must be one of {sorted(kinds)}, got {kind!r}")
        run = pb.CreateRunRequest(scenario=scenario or "", integrator=integrator)
        for k, v in (params or {}).items():
            run.params.append(_param(k, v))
        req = pb.AnalyzeRequest(run=run, kind=kinds[kind], period=period, tolerance=tolerance, param=param,
                                to=float(stop), steps=steps)
        setattr(req, "from", float(start))
        if warmup_steps is not None:
            req.warmup_steps = warmup_steps
        started = (await self._request("analyze", req)).analysis_started
        analysis = Analysis(self, started)
        analysis._on_orbit = on_orbit
        self._sweeps[analysis.id] = analysis
        self._adopt(analysis.id, analysis)
        return analysis

    async def analyze(self, kind="orbit", scenario=None, params=None, timeout=None, **options):
        """Runs a gait analysis to its end and returns its AnalysisResult (start_analysis's
        options)."""
        analysis = await self.start_analysis(kind, scenario, params, **options)
        return await analysis.result(timeout)

    async def sweep(self, spec, shard="", on_progress=None, timeout=None):
        """Runs a sweep to its end and returns its SweepTable."""
        sweep = await self.start_sweep(spec, shard, on_progress)
        return await sweep.result(timeout)

    async def download(self, run_id, kind="csv"):
        """A run's trajectory CSV (kind "csv") or summary JSON (kind "summary") as text, over
        HTTP on the server's port."""
        path = {"csv": "trajectory.csv", "summary": "summary.json"}[kind]
        u = urllib.parse.urlsplit(self.url)
        host, port = u.hostname, u.port or 80
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), self.timeout)
        except (OSError, asyncio.TimeoutError) as e:
            raise BipedConnectionError(f"cannot connect to {host}:{port}: {e}") from e
        auth = f"Authorization: Bearer {self._token}\r\n" if self._token else ""
        writer.write(f"GET /runs/{urllib.parse.quote(run_id)}/{path} HTTP/1.1\r\nHost: {host}:{port}\r\n"
                     f"{auth}Connection: close\r\n\r\n".encode())
        await writer.drain()
        data = await asyncio.wait_for(reader.read(), self.timeout)
        writer.close()
        head, _, body = data.partition(b"\r\n\r\n")
        status = int(head.split(b" ", 2)[1])
        headers = head.decode("latin-1").lower()
        if "transfer-encoding: chunked" in headers:
            body = _unchunk(body)
        text = body.decode()
        if status == 404:
            raise BipedError("unknown_run", f"no run '{run_id}' (HTTP 404)", "runId")
        if status != 200:
            raise BipedError(f"http_{status}", text.strip())
        return text

    async def close(self):
        if not self.closed:
            await self._ws.close()
        await self._reader

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        await self.close()


def _unchunk(body):
    out, rest = b"", body
    while rest:
        size_line, _, rest = rest.partition(b"\r\n")
        size = int(size_line.split(b";")[0], 16)
        if size == 0:
            break
        out += rest[:size]
        rest = rest[size + 2:]
    return out


async def connect(url="ws://127.0.0.1:8080/ws", *, token=None, binary=True, timeout=30.0,
                  owner_token=None):
    """Opens a connection. `binary` picks protobuf frames (the default) or JSON text frames;
    `token` (the server's access token) goes out as "Authorization: Bearer <token>".
    `owner_token` (an earlier client's `owner_token`) is presented in a hello at once, so the
    runs it owns are this connection's again; a token the server refuses raises BipedError."""
    headers = {"Authorization": f"Bearer {token}"} if token else None
    try:
        ws = await asyncio.wait_for(
            websockets.connect(url, extra_headers=headers, max_size=256 * 1024 * 1024,
                               ping_interval=20, ping_timeout=60, compression=None),
            timeout)
    except (OSError, asyncio.TimeoutError, websockets.InvalidHandshake, websockets.InvalidURI) as e:
        why = str(e)
        if getattr(e, "status_code", None) == 401:
            why += ": the token was refused" if token else ": the server needs an access token (token=...)"
        elif getattr(e, "status_code", None) == 403:
            why += ": this origin may not open a WebSocket here"
        raise BipedConnectionError(f"cannot connect to {url}: {why}") from e
    client = Client(ws, url, token, binary, timeout)
    if owner_token is not None:
        try:
            await client.hello(owner_token=owner_token)
        except BaseException:
            await client.close()
            raise
    return client
