// MCAP recordings read with the official TypeScript reader (@mcap/core, zstd from @mcap/support)
// and decoded with protobufjs from the schemas the files carry: a biped-sim run --mcap file and
// the server's /runs/{id}/recording.mcap of the same run. Every record valid (the stream
// reader with CRCs on), the summary and indexes present and consistent, the data section's CRC
// right, one state and one GRF message per CSV row with the CSV's values, the steps of
// summary.json; the server's download the same bytes as biped-sim's and, after a kill -9 and a
// restart on the same --data-dir, as before; a download cut by kill -9 never complete; bad
// requests answered with a status and a message.

import { test, after } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import http from "node:http";
import { tmpdir } from "node:os";
import { join } from "node:path";
import zlib from "node:zlib";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

import { startServer as startBipedServer, waitFor } from "../support/server.mjs";

const simPath = process.env.BIPED_SIM_PATH ?? "../../build/core/biped-sim";
const work = mkdtempSync(join(tmpdir(), "biped-mcap-"));
after(() => rmSync(work, { recursive: true, force: true }));
const decompressHandlers = await loadDecompressHandlers();

const kMagic = Buffer.from([0x89, 0x4d, 0x43, 0x41, 0x50, 0x30, 0x0d, 0x0a]);
const kTopics = ["state", "grf", "step", "events", "scene"];

// ---------------------------------------------------------------------------------------------
// reading

/** Reads a whole MCAP: checks every record and index; returns the decoded messages by topic. */
async function readMcap(bytes, runId) {
  assert.ok(bytes.subarray(0, 8).equals(kMagic), "leading magic");
  assert.ok(bytes.subarray(bytes.length - 8).equals(kMagic), "trailing magic");

  // every record in order, CRCs of the chunks checked
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(bytes);
  const kinds = {};
  let header, dataEnd, footer;
  for (let rec; (rec = stream.nextRecord());) {
    kinds[rec.type] = (kinds[rec.type] ?? 0) + 1;
    if (rec.type === "Header") header = rec;
    if (rec.type === "DataEnd") dataEnd = rec;
    if (rec.type === "Footer") footer = rec;
  }
  assert.ok(stream.done(), "the stream reader reached the end");
  assert.equal(header.profile, "");
  for (const kind of ["Schema", "Channel", "Message", "MessageIndex", "Statistics", "ChunkIndex", "SummaryOffset"]) {
    assert.ok(kinds[kind] > 0, `${kind} records present`);
  }
  // schemas and channels in the data section and again in the summary
  assert.equal(kinds.Schema, 10);
  assert.equal(kinds.Channel, 10);
  // the data section's CRC: every byte before the DataEnd record
  const dataEndAt = Number(footer.summaryStart) - (1 + 8 + 4);
  assert.equal(bytes[dataEndAt], 0x0f, "the data end record just before the summary");
  assert.equal(dataEnd.dataSectionCrc, zlib.crc32(bytes.subarray(0, dataEndAt)), "data section CRC");

  // the indexed reader: footer, summary CRC, summary offsets, statistics, chunk indexes
  const readable = { size: async () => BigInt(bytes.length), read: async (o, n) => bytes.subarray(Number(o), Number(o + n)) };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const stats = reader.statistics;
  assert.ok(stats, "statistics in the summary");
  assert.equal(reader.chunkIndexes.length, stats.chunkCount);
  assert.equal(stats.schemaCount, 5);
  assert.equal(stats.channelCount, 5);
  assert.equal(kinds.ChunkIndex, stats.chunkCount);
  assert.deepEqual([...reader.summaryOffsetsByOpcode.keys()].sort((a, b) => a - b), [0x03, 0x04, 0x08, 0x0b]);
  assert.deepEqual([...reader.channelsById.values()].map((c) => c.topic), kTopics.map((t) => `/runs/${runId}/${t}`));
  for (const c of reader.channelsById.values()) {
    assert.equal(c.messageEncoding, "protobuf");
    assert.equal(reader.schemasById.get(c.schemaId).encoding, "protobuf");
  }
  for (const ci of reader.chunkIndexes) {
    assert.equal(ci.compression, "zstd");
    assert.ok(ci.uncompressedSize <= 1024n * 1024n + 64n * 1024n, "chunks of about 1 MiB");
    assert.equal(BigInt([...ci.messageIndexOffsets.keys()].length) > 0n, true);
  }
  const total = [...stats.channelMessageCounts.values()].reduce((a, b) => a + b, 0n);
  assert.equal(total, stats.messageCount);

  // decode every message with its channel's schema (a FileDescriptorSet)
  const types = new Map();
  for (const c of reader.channelsById.values()) {
    const schema = reader.schemasById.get(c.schemaId);
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    types.set(c.id, { topic: c.topic.split("/").pop(), type: root.lookupType(schema.name) });
  }
  const byTopic = Object.fromEntries(kTopics.map((t) => [t, []]));
  let count = 0n, lastTime = 0n;
  const seq = new Map();
  for await (const m of reader.readMessages()) {
    const { topic, type } = types.get(m.channelId);
    assert.ok(m.logTime >= lastTime, "messages in time order");
    lastTime = m.logTime;
    assert.equal(m.publishTime, m.logTime);
    assert.equal(m.sequence, seq.get(m.channelId) ?? 0);
    seq.set(m.channelId, m.sequence + 1);
    // field names as the schema spells them (snake_case)
    byTopic[topic].push({ logTime: m.logTime, ...type.toObject(type.decode(m.data), { defaults: true, enums: String, longs: Number }) });
    ++count;
  }
  assert.equal(count, stats.messageCount);
  for (const [id, { topic }] of types) assert.equal(BigInt(byTopic[topic].length), stats.channelMessageCounts.get(id) ?? 0n);
  return { byTopic, stats, reader };
}

/** The CSV as rows of text fields (header dropped). */
function csvRows(text) {
  const lines = text.trim().split("\n");
  assert.equal(lines[0].split(",")[0], "t");
  return lines.slice(1).map((l) => l.split(","));
}

const g9 = (v) => Number(v.toPrecision(9));
/** The decoded state and GRF channels equal the CSV row for row (its %.9g, its %.6f time). */
function expectEqualToCsv(byTopic, rows) {
  assert.equal(byTopic.state.length, rows.length, "a state message per CSV row");
  assert.equal(byTopic.grf.length, rows.length, "a GRF message per CSV row");
  for (let i = 0; i < rows.length; ++i) {
    const s = byTopic.state[i], g = byTopic.grf[i], r = rows[i];
    const n = (k) => Number(r[k]);
    const where = `row ${i}`;
    assert.equal(s.logTime, BigInt(i) * 1000000n, where);
    assert.equal(s.seq, i, where);
    assert.equal(s.sim_time.toFixed(6), r[0], where);
    assert.deepEqual([g9(s.cm.x), g9(s.cm.z), g9(s.cm_velocity.x), g9(s.cm_velocity.z), g9(s.pitch)],
                     [n(1), n(2), n(3), n(4), n(5)], where);
    assert.equal(s.phase, r[6] === "stance" ? "PHASE_STANCE" : "PHASE_FLIGHT", where);
    assert.equal(s.stance_leg, n(7), where);
    assert.equal(g.stance_leg, n(7), where);
    assert.deepEqual([g9(g.force.x), g9(g.force.z), g9(s.grf.x), g9(s.grf.z)], [n(10), n(11), n(10), n(11)], where);
    assert.deepEqual([g9(s.eri), g9(s.hip.x), g9(s.hip.z)], [n(12), n(13), n(14)], where);
    assert.deepEqual(s.leg_angle.map(g9).concat(s.leg_length.map(g9)), [n(15), n(16), n(17), n(18)], where);
    // the CSV's leg_angle and leg_length are one leg's (the stance leg, the landing leg in flight)
    assert.ok([n(15), n(16)].includes(n(8)) && [n(17), n(18)].includes(n(9)), where);
    assert.equal(s.slide, n(19), where);
    if (s.stance_leg >= 0) assert.equal(g.foot.x, s.stance_foot.x, where);
  }
}

/** Steps: one per STEP_COMPLETE event, with its metrics; equal to summary.json's completed steps. */
function expectSteps(byTopic, summary) {
  const complete = byTopic.events.filter((e) => e.type === "EVENT_TYPE_STEP_COMPLETE");
  assert.ok(complete.length > 3);
  assert.equal(byTopic.step.length, complete.length);
  for (let i = 0; i < complete.length; ++i) {
    const step = byTopic.step[i], json = summary.steps[i];
    assert.equal(step.index, json.index);
    assert.equal(step.t_touchdown, json.t_touchdown);
    assert.equal(step.eri, json.eri);
    assert.equal(step.vx_i, json.vx_i);
    assert.equal(step.stance_force, json.R ?? json.stance_force);
    assert.equal(step.logTime, complete[i].logTime);
  }
  // touchdowns in the events: as many as summary.json's steps
  assert.equal(byTopic.events.filter((e) => e.type === "EVENT_TYPE_TOUCHDOWN").length, summary.step_count);
}

/** The scene: 30 per simulated second, the biped and the ground, the GRF arrow in stance. */
function expectScene(byTopic, lastTick) {
  assert.equal(byTopic.scene.length, Math.floor((lastTick * 30) / 1000) + 1);
  let arrows = 0;
  for (const u of byTopic.scene) {
    assert.deepEqual(u.entities.map((e) => e.id), ["biped", "ground"]);
    const biped = u.entities[0];
    assert.equal(biped.frame_id, "world");
    assert.equal(biped.lines.length, 3);
    assert.equal(biped.spheres.length, 4);
    assert.equal(BigInt(biped.timestamp.seconds) * 1000000000n + BigInt(biped.timestamp.nanos), u.logTime);
    for (const l of biped.lines) for (const p of l.points) assert.equal(p.y, 0, "in the sagittal plane");
    arrows += biped.arrows.length;
  }
  assert.ok(arrows > 0, "the GRF drawn in stance");
}

// ---------------------------------------------------------------------------------------------
// the server

const startServer = (args) => startBipedServer({ args });

class Api {
  static async connect(port, token) {
    const ws = new WebSocket(`ws://127.0.0.1:${port}/ws`, { headers: { Authorization: `Bearer ${token}` } });
    await new Promise((resolve, reject) => { ws.once("open", resolve); ws.once("error", reject); });
    return new Api(ws);
  }
  constructor(ws) {
    this.ws = ws;
    this.next = 1;
    this.pending = new Map();
    ws.on("message", (data) => {
      const m = JSON.parse(data.toString());
      const waiting = this.pending.get(m.requestId);
      if (waiting) { this.pending.delete(m.requestId); waiting(m); }
    });
  }
  request(type, body) {
    const requestId = `m${this.next++}`;
    this.ws.send(JSON.stringify({ requestId, [type]: body }));
    return new Promise((resolve) => this.pending.set(requestId, resolve));
  }
  close() { this.ws.close(); }
}

/** GET over HTTP/1.1: {status, type, body, complete} (complete: the chunked body's end arrived). */
function get(port, path, { token, onFirstBytes } = {}) {
  return new Promise((resolve, reject) => {
    const req = http.get({ host: "127.0.0.1", port, path, headers: token ? { Authorization: `Bearer ${token}` } : {} }, (res) => {
      const parts = [];
      let first = true;
      const done = () => resolve({ status: res.statusCode, type: res.headers["content-type"], headers: res.headers,
                                   body: Buffer.concat(parts), complete: res.complete });
      res.on("data", (d) => {
        parts.push(d);
        if (first && onFirstBytes) { first = false; onFirstBytes(res); }
      });
      res.on("end", done);
      res.on("error", done);   // a body cut short: what arrived, not complete
      res.on("aborted", done);
    });
    req.on("error", reject);
  });
}

const token = "mcap-test-token-0123456789";
const tokenFile = join(work, "token.txt");
writeFileSync(tokenFile, `${token}\n`);
const request = { scenario: "steady", params: [{ key: "controller", text: "regulated" }], durationS: 3,
                  pacing: "PACING_AS_FAST_AS_POSSIBLE" };

async function finishedRun(api, extra = {}) {
  const created = await api.request("createRun", { ...request, ...extra });
  assert.ok(created.runCreated, JSON.stringify(created.error));
  const id = created.runCreated.run.runId;
  await waitFor(async () => {
    const r = (await api.request("getRun", { runId: id })).run.run;
    return r.status === "RUN_STATUS_FINISHED" || r.status === "RUN_STATUS_FALLEN";
  }, { what: `run ${id} to end` });
  return id;
}

// ---------------------------------------------------------------------------------------------

test("biped-sim run --mcap: every record valid, indexes consistent, the CSV's rows and values", async () => {
  const mcap = join(work, "sim.mcap"), csv = join(work, "sim.csv"), summary = join(work, "sim.json");
  execFileSync(simPath, ["run", "steady", "--set", "controller=regulated", "--duration", "3", "--mcap", mcap,
                         "--csv", csv, "--summary", summary, "--quiet"]);
  const { byTopic, stats } = await readMcap(readFileSync(mcap), "sim");
  const rows = csvRows(readFileSync(csv, "utf8"));
  assert.equal(rows.length, 3001);
  expectEqualToCsv(byTopic, rows);
  expectSteps(byTopic, JSON.parse(readFileSync(summary, "utf8")));
  expectScene(byTopic, 3000);
  assert.equal(stats.messageEndTime, 3000000000n);
  // bad input: a run id that cannot name a topic
  assert.throws(() => execFileSync(simPath, ["run", "steady", "--mcap", mcap, "--mcap-run-id", "a/b"], { stdio: "pipe" }),
                (e) => e.status === 2 && /--mcap-run-id takes 1 to 64 of/.test(e.stderr.toString()));
  assert.throws(() => execFileSync(simPath, ["run", "steady", "--mcap", join(work, "no/such/dir/x.mcap")], { stdio: "pipe" }),
                (e) => e.status === 1 && /cannot write/.test(e.stderr.toString()));
});

test("the server's recording.mcap: the CSV's rows, biped-sim's bytes, the same after kill -9 and a restart", async () => {
  const dataDir = join(work, "data");
  let server = await startServer(["--data-dir", dataDir, "--token-file", tokenFile]);
  let api = await Api.connect(server.port, token);
  const id = await finishedRun(api);
  api.close();

  const live = await get(server.port, `/runs/${id}/recording.mcap`, { token });
  assert.equal(live.status, 200, live.body.toString());
  assert.equal(live.type, "application/x-mcap");
  assert.equal(live.headers["transfer-encoding"], "chunked");
  assert.ok(live.complete);
  const csv = await get(server.port, `/runs/${id}/trajectory.csv`, { token });
  const summary = await get(server.port, `/runs/${id}/summary.json`, { token });
  const { byTopic } = await readMcap(live.body, id);
  const rows = csvRows(csv.body.toString());
  expectEqualToCsv(byTopic, rows);
  expectSteps(byTopic, JSON.parse(summary.body.toString()));
  expectScene(byTopic, rows.length - 1);

  // biped-sim's recording of the same run, named by the server's id: the same bytes
  const simFile = join(work, "same.mcap");
  execFileSync(simPath, ["run", "steady", "--set", "controller=regulated", "--duration", "3", "--mcap", simFile,
                         "--mcap-run-id", id, "--quiet"]);
  assert.ok(readFileSync(simFile).equals(live.body), "biped-sim's MCAP equals the server's");

  // access and bad requests, as for the CSV
  const refused = await get(server.port, `/runs/${id}/recording.mcap`);
  assert.equal(refused.status, 401);
  assert.match(refused.body.toString(), /access token is required/);
  const unknown = await get(server.port, "/runs/r999/recording.mcap", { token });
  assert.equal(unknown.status, 404);
  assert.match(unknown.body.toString(), /r999/);
  const wrong = await get(server.port, `/runs/${id}/recording.bin`, { token });
  assert.equal(wrong.status, 404);
  assert.match(wrong.body.toString(), /recording\.mcap/);

  // killed and started again on the same folder: the recorded run's MCAP is the live one's
  await server.kill9();
  server = await startServer(["--data-dir", dataDir, "--token-file", tokenFile]);
  const again = await get(server.port, `/runs/${id}/recording.mcap`, { token });
  assert.equal(again.status, 200, again.body.toString());
  assert.ok(again.complete);
  assert.ok(again.body.equals(live.body), "the recorded run's MCAP equals the live run's, byte for byte");
  await server.kill9();

  // more ticks than max-csv-rows: 413 naming the limit
  server = await startServer(["--data-dir", dataDir, "--token-file", tokenFile, "--max-csv-rows", "1000"]);
  const tooLong = await get(server.port, `/runs/${id}/recording.mcap`, { token });
  assert.equal(tooLong.status, 413);
  assert.match(tooLong.body.toString(), /max-csv-rows 1000/);
  await server.kill9();
});

test("a server killed with kill -9 during an MCAP download leaves the transfer incomplete", async () => {
  const server = await startServer(["--token-file", tokenFile]);
  const api = await Api.connect(server.port, token);
  // a long run: its recording takes the download thread seconds to replay
  const id = await finishedRun(api, { durationS: 400 });
  api.close();
  const cut = await get(server.port, `/runs/${id}/recording.mcap`, {
    token,
    onFirstBytes: (res) => { res.pause(); server.kill9().then(() => res.resume()); },
  });
  assert.equal(cut.status, 200);
  assert.equal(cut.complete, false, "the chunked body's end never arrived");
  assert.ok(cut.body.length > 0);
  assert.ok(!cut.body.subarray(cut.body.length - 8).equals(kMagic), "no footer: not a whole file");
  // the reader refuses what arrived
  const readable = { size: async () => BigInt(cut.body.length), read: async (o, n) => cut.body.subarray(Number(o), Number(o + n)) };
  await assert.rejects(McapIndexedReader.Initialize({ readable, decompressHandlers }));
});
