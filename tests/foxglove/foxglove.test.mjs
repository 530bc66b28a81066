// biped-server's Foxglove WebSocket endpoint driven by the protocol's own client library
// (@foxglove/ws-protocol's FoxgloveClient over `ws`), with the messages decoded by protobufjs
// from the schemas the server advertises (FileDescriptorSets). A real server on loopback:
// serverInfo and its capabilities, the services, a run made by the createRun service and its
// channels advertised, subscriptions decoded, the CM moving and the GRF equal to the run's CSV
// at the messages' times, the server's time the run's simulated time, a parameter set and the
// stance force changed from the next stance, parameter updates, the run deleted and its
// channels unadvertised, an analysis through the analyze service; bad input answered with status messages while another client's stream
// carries on; the same endpoint on --foxglove-port at any path; the token and origin rules.

import { test, after } from "node:test";
import assert from "node:assert/strict";
import { mkdtempSync, rmSync, writeFileSync } from "node:fs";
import http from "node:http";
import net from "node:net";
import { tmpdir } from "node:os";
import { join } from "node:path";

import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

import { startServer as startBipedServer, waitFor } from "../support/server.mjs";

const { FoxgloveClient } = wsProtocol;

const work = mkdtempSync(join(tmpdir(), "biped-foxglove-"));
const servers = [];
after(async () => {
  for (const s of servers) await s.stop();
  rmSync(work, { recursive: true, force: true });
});

const token = "foxglove-test-token-0123456789";
const tokenFile = join(work, "token.txt");
writeFileSync(tokenFile, `${token}\n`);

// ---------------------------------------------------------------------------------------------
// the server

async function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.listen(0, "127.0.0.1", () => {
      const { port } = s.address();
      s.close(() => resolve(port));
    });
    s.on("error", reject);
  });
}

const startServer = async (args = []) => {
  const server = await startBipedServer({ args: ["--token-file", tokenFile, ...args] });
  servers.push(server);
  return server;
};

function get(port, path) {
  return new Promise((resolve, reject) => {
    const req = http.get({ host: "127.0.0.1", port, path, headers: { Authorization: `Bearer ${token}` } }, (res) => {
      const parts = [];
      res.on("data", (d) => parts.push(d));
      res.on("end", () => resolve({ status: res.statusCode, body: Buffer.concat(parts) }));
    });
    req.on("error", reject);
  });
}

// ---------------------------------------------------------------------------------------------
// a Foxglove client: FoxgloveClient with everything it hears kept, and waits on it

const decodeSchema = (base64) => protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(Buffer.from(base64, "base64")));

class Viewer {
  static async connect(url, { protocols = [FoxgloveClient.SUPPORTED_SUBPROTOCOL], headers } = {}) {
    const ws = new WebSocket(url, protocols, { headers: headers ?? { Authorization: `Bearer ${token}` } });
    const viewer = new Viewer(ws);
    await viewer.until(() => viewer.serverInfo, "serverInfo");
    return viewer;
  }

  constructor(ws) {
    this.ws = ws;
    this.client = new FoxgloveClient({ ws });
    this.serverInfo = null;
    this.channels = new Map();      // id -> channel, with its decoded type
    this.unadvertised = [];
    this.services = new Map();      // name -> service, with its request and response types
    this.statuses = [];
    this.parameterValues = [];
    this.responses = [];
    this.failures = [];
    this.times = [];
    this.messages = new Map();      // subscription id -> [{timestamp, value}]
    this.subscriptions = new Map(); // subscription id -> channel
    this.errors = [];
    this.closed = false;
    const c = this.client;
    c.on("serverInfo", (m) => { this.serverInfo = m; });
    c.on("advertise", (channels) => {
      for (const ch of channels) {
        const root = decodeSchema(ch.schema);
        this.channels.set(ch.id, { ...ch, type: root.lookupType(ch.schemaName) });
      }
    });
    c.on("unadvertise", (ids) => {
      for (const id of ids) { this.channels.delete(id); this.unadvertised.push(id); }
    });
    c.on("advertiseServices", (services) => {
      for (const s of services) {
        const reqRoot = decodeSchema(s.request.schema), repRoot = decodeSchema(s.response.schema);
        this.services.set(s.name, { ...s, requestType: reqRoot.lookupType(s.request.schemaName),
                                    responseType: repRoot.lookupType(s.response.schemaName) });
      }
    });
    c.on("status", (m) => this.statuses.push(m));
    c.on("parameterValues", (m) => this.parameterValues.push(m));
    c.on("serviceCallResponse", (m) => this.responses.push(m));
    c.on("serviceCallFailure", (m) => this.failures.push(m));
    c.on("time", (m) => this.times.push(m.timestamp));
    c.on("message", ({ subscriptionId, timestamp, data }) => {
      const ch = this.subscriptions.get(subscriptionId);
      assert.ok(ch, `a message of subscription ${subscriptionId}, which this client made`);
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      const value = ch.type.toObject(ch.type.decode(bytes), { defaults: true, enums: String, longs: Number });
      if (!this.messages.has(subscriptionId)) this.messages.set(subscriptionId, []);
      this.messages.get(subscriptionId).push({ timestamp, value });
    });
    c.on("error", (e) => this.errors.push(e));
    c.on("close", () => { this.closed = true; });
  }

  async until(probe, what, timeoutMs = 20000) {
    return waitFor(() => {
      if (this.closed) throw new Error(`the connection closed while waiting for ${what}`);
      return probe();
    }, { what, timeoutMs, intervalMs: 20 });
  }

  channel(runId, name) {
    for (const ch of this.channels.values()) if (ch.topic === `/runs/${runId}/${name}`) return ch;
    return null;
  }

  subscribe(runId, name) {
    const ch = this.channel(runId, name);
    assert.ok(ch, `channel /runs/${runId}/${name} advertised`);
    const id = this.client.subscribe(ch.id);
    this.subscriptions.set(id, ch);
    return id;
  }

  received(sub) { return this.messages.get(sub) ?? []; }

  async call(name, request) {
    // a call right after connecting waits for the services' advertisement
    const s = await this.until(() => this.services.get(name), `service ${name} advertised`);
    const callId = (this.nextCall = (this.nextCall ?? 0) + 1);
    const data = s.requestType.encode(s.requestType.fromObject(request)).finish();
    this.client.sendServiceCallRequest({ serviceId: s.id, callId, encoding: "protobuf", data });
    const answer = await this.until(() => this.responses.find((r) => r.callId === callId) ??
                                          this.failures.find((f) => f.callId === callId), `the answer to ${name}`);
    if (answer.message !== undefined) return { failure: answer.message };
    assert.equal(answer.encoding, "protobuf");
    return s.responseType.toObject(s.responseType.decode(answer.data), { defaults: true, enums: String, longs: Number });
  }

  async statusAfter(count, pattern, what) {
    const s = await this.until(() => this.statuses.slice(count).find((m) => pattern.test(m.message)), what);
    assert.equal(s.level, 2, `${what}: level error`);
    return s;
  }

  close() { this.client.close(); }
}

const paperRun = (extra = {}) => ({ scenario: "steady", duration_s: 3, pacing: "PACING_REALTIME", ...extra });

function csvRows(text) {
  const lines = text.trim().split("\n");
  const header = lines[0].split(",");
  return { header, rows: lines.slice(1).map((l) => l.split(",")) };
}
const g9 = (v) => Number(v.toPrecision(9));

// ---------------------------------------------------------------------------------------------

test("serverInfo, services, a run's channels; messages decoded from the advertised schemas equal the CSV", async () => {
  const server = await startServer();
  const viewer = await Viewer.connect(`ws://127.0.0.1:${server.port}/foxglove`);
  assert.equal(viewer.ws.protocol, "foxglove.websocket.v1");
  assert.equal(viewer.serverInfo.name, "biped-server");
  for (const cap of ["parameters", "parametersSubscribe", "services", "time"]) {
    assert.ok(viewer.serverInfo.capabilities.includes(cap), `capability ${cap}`);
  }
  await viewer.until(() => viewer.services.has("createRun") && viewer.services.has("controlRun"), "the services");
  assert.equal(viewer.services.get("createRun").request.schemaName, "biped.v1.CreateRunRequest");
  assert.equal(viewer.services.get("createRun").response.schemaName, "biped.v1.CreateRunReply");

  // createRun: its channels are advertised (before its answer)
  const created = await viewer.call("createRun", paperRun());
  assert.equal(created.failure, undefined, created.failure);
  const id = created.run.run_id;
  assert.ok(id);
  const expected = { state: "biped.v1.Frame", grf: "biped.v1.GroundReaction", step: "biped.v1.StepMetrics",
                     events: "biped.v1.Event", scene: "foxglove.SceneUpdate" };
  for (const [name, schema] of Object.entries(expected)) {
    const ch = viewer.channel(id, name);
    assert.ok(ch, `/runs/${id}/${name} advertised once createRun answered`);
    assert.equal(ch.encoding, "protobuf");
    assert.equal(ch.schemaEncoding, "protobuf");
    assert.equal(ch.schemaName, schema);
  }

  const subs = Object.fromEntries(Object.keys(expected).map((name) => [name, viewer.subscribe(id, name)]));
  viewer.client.subscribeParameterUpdates([`/runs/${id}/stance_force`]);
  await viewer.until(() => viewer.received(subs.state).length >= 15, "half a second of frames");

  // a parameter: read, set live, acknowledged with its new value
  viewer.client.getParameters([`/runs/${id}/stance_force`, `/runs/${id}/rate`, "/runs/nosuch/x"], "get-1");
  const got = await viewer.until(() => viewer.parameterValues.find((p) => p.id === "get-1"), "getParameters' answer");
  assert.deepEqual(got.parameters.map((p) => [p.name, p.value]),
                   [[`/runs/${id}/stance_force`, 1400], [`/runs/${id}/rate`, 30]]);
  assert.ok(viewer.statuses.some((s) => s.level === 1 && /no parameter \/runs\/nosuch\/x/.test(s.message)));
  const setAt = viewer.received(subs.state).at(-1).value.sim_time;
  viewer.client.setParameters([{ name: `/runs/${id}/stance_force`, value: 1500 }], "set-1");
  const ack = await viewer.until(() => viewer.parameterValues.find((p) => p.id === "set-1"), "setParameters' answer");
  assert.deepEqual(ack.parameters.map((p) => [p.name, p.value]), [[`/runs/${id}/stance_force`, 1500]]);
  await viewer.until(() => viewer.parameterValues.find((p) => !p.id && p.parameters.some((q) => q.value === 1500)),
                     "the parameter update of a watched parameter");

  // to the run's end (3 s of simulated time in real time)
  await viewer.until(() => viewer.received(subs.events).some((e) => e.value.type === "EVENT_TYPE_FINISHED" ||
                                                                   e.value.type === "EVENT_TYPE_FALL"),
                     "the run's end", 20000);
  await new Promise((r) => setTimeout(r, 200));

  const states = viewer.received(subs.state), grfs = viewer.received(subs.grf);
  // 30 Hz of a 3 s run, give or take the start and end
  assert.ok(states.length >= 60 && states.length <= 110, `${states.length} state messages at 30 Hz`);
  assert.ok(grfs.length >= 60, `${grfs.length} GRF messages`);
  // timestamps are the simulated time; the CM moves forward
  for (const m of states) {
    assert.equal(m.timestamp, BigInt(Math.round(m.value.sim_time * 1e9)));
    assert.equal(m.value.run_id, id);
  }
  assert.ok(states.at(-1).value.cm.x > states[0].value.cm.x + 5, "the CM moved more than 5 m forward");
  // the server's time: the run's simulated time, in order
  assert.ok(viewer.times.length >= 60, `${viewer.times.length} time messages`);
  for (let i = 1; i < viewer.times.length; ++i) assert.ok(viewer.times[i] >= viewer.times[i - 1]);
  assert.ok(viewer.times.at(-1) >= states.at(-1).timestamp - 100000000n);

  // the GRF and the state at each message's time equal the CSV's row of that time
  const csv = await get(server.port, `/runs/${id}/trajectory.csv`);
  assert.equal(csv.status, 200);
  const { header, rows } = csvRows(csv.body.toString());
  const col = (name) => { const i = header.indexOf(name); assert.ok(i >= 0, `CSV column ${name}`); return i; };
  const [cT, cX, cZ, cFx, cFz] = [col("t"), col("x"), col("z"), col("grf_x"), col("grf_z")];
  let inStance = 0;
  for (const g of grfs) {
    const tick = Math.round(g.value.sim_time * 1000);
    const r = rows[tick];
    assert.ok(r, `a CSV row at t=${g.value.sim_time}`);
    assert.equal(Number(r[cT]).toFixed(6), g.value.sim_time.toFixed(6));
    assert.deepEqual([g9(g.value.force.x), g9(g.value.force.z)], [Number(r[cFx]), Number(r[cFz])], `GRF at t=${r[cT]}`);
    if (g.value.stance_leg >= 0) ++inStance;
  }
  assert.ok(inStance > 10, "GRF messages in stance");
  for (const s of states) {
    const r = rows[Math.round(s.value.sim_time * 1000)];
    assert.deepEqual([g9(s.value.cm.x), g9(s.value.cm.z)], [Number(r[cX]), Number(r[cZ])], `CM at t=${r[cT]}`);
  }

  // steps: the stance force is 1400 N until the change, 1500 N from the next stance on
  const steps = viewer.received(subs.step).map((m) => m.value);
  assert.ok(steps.length >= 4, `${steps.length} steps`);
  const before = steps.filter((s) => s.t_touchdown + s.t_contact < setAt);
  const afterChange = steps.filter((s) => s.t_touchdown > setAt + 0.002);
  assert.ok(before.length >= 1 && afterChange.length >= 1, `steps before (${before.length}) and after (${afterChange.length}) the change`);
  for (const s of before) assert.equal(s.stance_force, 1400);
  for (const s of afterChange) assert.equal(s.stance_force, 1500);
  assert.ok(viewer.received(subs.events).some((e) => e.value.type === "EVENT_TYPE_PARAM_CHANGE" &&
                                                     e.value.key === "stance_force" && e.value.value === 1500));

  // the scene: the biped and the ground in the sagittal plane
  const scenes = viewer.received(subs.scene);
  assert.ok(scenes.length >= 60);
  for (const u of scenes) {
    assert.deepEqual(u.value.entities.map((e) => e.id), ["biped", "ground"]);
    for (const l of u.value.entities[0].lines) for (const p of l.points) assert.equal(p.y, 0);
  }
  assert.ok(scenes.some((u) => u.value.entities[0].arrows.length === 1), "the GRF arrow in stance");

  // the rate as a parameter: 10 Hz from now on
  viewer.client.setParameters([{ name: `/runs/${id}/rate`, value: 10 }], "rate-1");
  const rate = await viewer.until(() => viewer.parameterValues.find((p) => p.id === "rate-1"), "the rate's answer");
  assert.deepEqual(rate.parameters.map((p) => [p.name, p.value]), [[`/runs/${id}/rate`, 10]]);

  // controlRun DELETE: the run's channels are unadvertised
  const channelIds = Object.keys(expected).map((name) => viewer.channel(id, name).id);
  const deleted = await viewer.call("controlRun", { run_id: id, action: "CONTROL_ACTION_DELETE" });
  assert.equal(deleted.failure, undefined, deleted.failure);
  await viewer.until(() => channelIds.every((c) => viewer.unadvertised.includes(c)), "the run's channels unadvertised");
  assert.equal(viewer.channel(id, "state"), null);
  assert.deepEqual(viewer.errors, []);
  viewer.close();
});

test("bad input gets status messages; the connection and another client carry on", async () => {
  const server = await startServer(["--max-message-bytes", "4096"]);
  const watcher = await Viewer.connect(`ws://127.0.0.1:${server.port}/foxglove`);
  await watcher.until(() => watcher.services.has("createRun"), "the services");
  const created = await watcher.call("createRun", paperRun({ duration_s: 30 }));
  const id = created.run.run_id;
  const watched = watcher.subscribe(id, "state");
  await watcher.until(() => watcher.received(watched).length > 5, "the watcher's frames");

  const bad = await Viewer.connect(`ws://127.0.0.1:${server.port}/foxglove`);
  await bad.until(() => bad.channel(id, "state"), "the run advertised to a second client");
  const cases = [
    [() => bad.ws.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: 7, channelId: 987654 }] })),
     /unknown channel id 987654/, "an unknown channel"],
    [() => bad.ws.send(JSON.stringify({ op: "unsubscribe", subscriptionIds: [4242] })), /unknown subscription id 4242/,
     "an unknown subscription"],
    [() => bad.ws.send(JSON.stringify({ op: "frobnicate" })), /unknown op 'frobnicate'/, "an unknown op"],
    [() => bad.ws.send("{\"op\": \"subscribe\", "), /malformed JSON/, "malformed JSON"],
    [() => bad.ws.send(JSON.stringify([1, 2])), /JSON object/, "JSON that is not an object"],
    [() => bad.ws.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: -1, channelId: 1 }] })),
     /subscriptions\[0\]\.id must be an integer/, "a negative id"],
    [() => bad.ws.send(Buffer.from([0x07, 1, 2, 3])), /unknown binary opcode 0x07/, "a bad binary opcode"],
    [() => bad.ws.send(Buffer.from([0x02, 1, 0])), /fewer than its 13-byte header/, "a truncated service call"],
    [() => bad.ws.send(Buffer.from([0x01, 1, 0, 0, 0, 9])), /no clientPublish capability/, "client publishing"],
    [() => bad.ws.send(JSON.stringify({ op: "advertise", channels: [] })), /not supported/, "a client advertise"],
    [() => bad.ws.send(JSON.stringify({ op: "setParameters", parameters: [{ name: `/runs/${id}/stance_force`, value: true }] })),
     /must be a number or a string/, "a parameter of the wrong type"],
    [() => bad.client.setParameters([{ name: `/runs/${id}/stance_force`, value: -5 }]), /stance_force/, "a value out of range"],
    [() => bad.client.setParameters([{ name: "stance_force", value: 1 }]), /is not a parameter name/, "a bad parameter name"],
    [() => bad.client.setParameters([{ name: `/runs/${id}/rate`, value: 0 }]), /the rate must be a number in/, "a zero rate"],
    [() => bad.ws.send("x".repeat(5000)), /the limit is 4096 \(max-message-bytes\)/, "an oversized message"],
  ];
  for (const [send, pattern, what] of cases) {
    const count = bad.statuses.length;
    send();
    await bad.statusAfter(count, pattern, what);
  }
  // a service that does not exist, a request that does not parse
  bad.client.sendServiceCallRequest({ serviceId: 99, callId: 1001, encoding: "protobuf", data: new Uint8Array() });
  await bad.until(() => bad.failures.find((f) => f.callId === 1001 && /unknown service id 99/.test(f.message)), "an unknown service");
  bad.client.sendServiceCallRequest({ serviceId: bad.services.get("createRun").id, callId: 1002, encoding: "protobuf",
                                      data: new Uint8Array([0xff, 0xff, 0xff]) });
  await bad.until(() => bad.failures.find((f) => f.callId === 1002 && /does not parse as biped.v1.CreateRunRequest/.test(f.message)),
                  "a request that does not parse");
  const scenario = await bad.call("createRun", { scenario: "no-such-scenario" });
  assert.match(scenario.failure, /scenario/);

  // the bad client still works, and the watcher's stream never stopped
  const sub = bad.subscribe(id, "state");
  await bad.until(() => bad.received(sub).length > 5, "the bad client's frames after it all");
  const seen = watcher.received(watched).length;
  await watcher.until(() => watcher.received(watched).length > seen + 10, "the watcher's frames go on");
  assert.ok(server.alive());
  assert.deepEqual(bad.errors, []);
  bad.close();
  watcher.close();
});

test("--foxglove-port: the protocol at any path; foxglove.sdk.v1; the token and origin rules", async () => {
  const foxglovePort = await freePort();
  const server = await startServer(["--foxglove-port", String(foxglovePort)]);
  // the apps connect with no path
  const viewer = await Viewer.connect(`ws://127.0.0.1:${foxglovePort}`);
  assert.equal(viewer.ws.protocol, "foxglove.websocket.v1");
  const created = await viewer.call("createRun", paperRun());
  await viewer.until(() => viewer.channel(created.run.run_id, "scene"), "the new run advertised");
  // the analyze service: answered with the analysis' result
  const orbit = await viewer.call("analyze", { run: { scenario: "steady", params: [{ key: "controller", text: "regulated" }] },
                                               kind: "ANALYSIS_KIND_ORBIT" });
  assert.equal(orbit.failure, undefined, orbit.failure);
  assert.equal(orbit.kind, "ANALYSIS_KIND_ORBIT");
  assert.equal(orbit.orbits.length, 1);
  assert.ok(orbit.orbits[0].converged, JSON.stringify(orbit.orbits[0]));
  const unset = await viewer.call("analyze", { run: { scenario: "steady" } });
  assert.match(unset.failure, /analyze\.kind/);
  // an articulated run's scene bends each leg at its knee, the thigh's length from the hip
  const artic = await viewer.call("createRun", paperRun({ params: [{ key: "model", text: "articulated" }] }));
  assert.equal(artic.failure, undefined, artic.failure);
  await viewer.until(() => viewer.channel(artic.run.run_id, "scene"), "the articulated run advertised");
  const articScene = viewer.subscribe(artic.run.run_id, "scene");
  await viewer.until(() => viewer.received(articScene).length >= 3, "an articulated run's scenes");
  const thighs = [];
  for (const u of viewer.received(articScene)) {
    const lines = u.value.entities[0].lines;
    assert.deepEqual(lines.map((l) => l.points.length), [2, 3, 3], "the torso, and each leg through its knee");
    for (const [hip, knee] of lines.slice(1).map((l) => l.points)) thighs.push(Math.hypot(knee.x - hip.x, knee.z - hip.z));
  }
  assert.ok(thighs[0] > 0.3 && thighs[0] < 0.5, `a thigh ${thighs[0]} m long`);
  for (const l of thighs) assert.ok(Math.abs(l - thighs[0]) < 1e-6, `every thigh as long as the first: ${l} against ${thighs[0]}`);
  viewer.close();
  // the newer subprotocol name
  const sdk = await Viewer.connect(`ws://127.0.0.1:${server.port}/foxglove`, { protocols: ["foxglove.sdk.v1"] });
  assert.equal(sdk.ws.protocol, "foxglove.sdk.v1");
  await sdk.until(() => sdk.channel(created.run.run_id, "state"), "runs advertised on connecting");
  sdk.close();
  // the token in the URL, as the apps can give it
  const byQuery = await Viewer.connect(`ws://127.0.0.1:${foxglovePort}/?token=${token}`, { headers: {} });
  byQuery.close();

  const refused = (url, options) => new Promise((resolve) => {
    const ws = new WebSocket(url, options.protocols ?? ["foxglove.websocket.v1"], { headers: options.headers ?? {} });
    ws.on("unexpected-response", (req, res) => resolve(res.statusCode));
    ws.on("open", () => { ws.close(); resolve("opened"); });
    ws.on("error", () => {});
  });
  assert.equal(await refused(`ws://127.0.0.1:${foxglovePort}`, {}), 401, "no token");
  assert.equal(await refused(`ws://127.0.0.1:${server.port}/foxglove`, {}), 401, "no token on /foxglove");
  assert.equal(await refused(`ws://127.0.0.1:${foxglovePort}`, { headers: { Authorization: `Bearer ${token}`,
                                                                        Origin: "http://evil.example" } }), 403, "a foreign origin");
  assert.equal(await refused(`ws://127.0.0.1:${foxglovePort}`, { protocols: ["biped.v1"],
                                                                  headers: { Authorization: `Bearer ${token}` } }),
               400, "no Foxglove subprotocol");
  assert.ok(server.alive());
});
