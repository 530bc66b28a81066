// The viewer in a real Chromium against a real biped-server on loopback: everything the issue
// asks the page to show, checked through the page and, independently, through the API.
// Screenshots of each state are kept under $BIPED_BROWSER_ARTIFACTS.
import { test, describe, before, after } from "node:test";
import assert from "node:assert/strict";
import { readFileSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { checkPrerequisites, startServer, ApiClient, openBrowser, snap, waitFor, sleep, paramValue } from "./support.mjs";

let server, api, browser, page, demoRunId;
const FRAME_RATE_HZ = 100;  // the viewer's subscription rate: frames on the same grid as ours

// what the figure drew last and a plot's latest points, marks, x range: the page computes them when asked
const drawn = (pane = "a", on = page) => on.locator(`#pane-${pane} canvas.figure`).evaluate((c) => (c.dataset.drawn ? c.drawnState() : null));
const plotHook = (pane, name, key, on = page) => on.locator(`#pane-${pane} figure[data-plot="${name}"]`).evaluate((box, k) => box.plotHook(k), key);
const plotData = (pane, name, key) => (["latest", "mark-times"].includes(key)
  ? plotHook(pane, name, key).then((v) => JSON.stringify(v))
  : page.locator(`#pane-${pane} figure[data-plot="${name}"]`).getAttribute(`data-${key}`));
const text = (selector) => page.locator(selector).first().textContent();
/** A plot's points and the times of its oldest and newest, read in one go (they change together). */
const plotState = (pane, name, on = page) => on.locator(`#pane-${pane} figure[data-plot="${name}"]`).evaluate((box) => ({
  points: Number(box.dataset.points), first: box.dataset.first === "" ? null : Number(box.dataset.first),
  last: box.dataset.last === "" ? null : Number(box.dataset.last) }));
/** Waits until the pane shows `runId` with its past streamed in (the server's EVENT_TYPE_HISTORY_END). */
async function joined(pane, runId, on = page) {
  const el = on.locator(`#pane-${pane}`);
  await waitFor(async () => (await el.getAttribute("data-run-id")) === runId && (await el.getAttribute("data-history")) === "joined",
                // the past is replayed on the server's download threads, below live runs in
                // priority: on a busy machine it takes a while
                { what: `pane ${pane} to show ${runId} with its past`, timeoutMs: 30000 });
}
/**
 * Records, from before the page's scripts run, every value the figure's data-drawn and the pane's
 * data-history take, and the frames and events the page's WebSocket receives.
 */
const recordPaneChanges = (on) => on.addInitScript(() => {
  window.__drawnTimes = [];
  window.__history = [];
  window.__stream = [];  // {seq, simTime} of each frame, {type} of each event, in the order received
  const Native = window.WebSocket;
  window.WebSocket = class extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (e) => {
        const m = typeof e.data === "string" ? JSON.parse(e.data) : {};
        if (m.frame) window.__stream.push({ seq: m.frame.seq ?? 0, simTime: m.frame.simTime ?? 0 });
        else if (m.event) window.__stream.push({ type: m.event.type });
      });
    }
  };
  new MutationObserver((changes) => {
    for (const c of changes) {
      if (c.attributeName === "data-drawn" && c.target.dataset.drawn) window.__drawnTimes.push(Number(c.target.dataset.drawn));
      if (c.attributeName === "data-history" && c.target.id === "pane-a") window.__history.push(c.target.dataset.history);
    }
  }).observe(document, { attributes: true, subtree: true, attributeFilter: ["data-drawn", "data-history"] });
});

/** Waits until the pane (of `on`, the page by default) has drawn frames spanning `seconds` of simulated time; returns [first, last]. */
async function drawnAdvance(pane, seconds, on = page) {
  const first = await waitFor(() => drawn(pane, on), { what: `pane ${pane} to draw` });
  const last = await waitFor(async () => { const d = await drawn(pane, on); return d && d.simTime >= first.simTime + seconds && d; },
                             { what: `pane ${pane} to advance ${seconds} s`, timeoutMs: 20000 });
  return [first, last];
}

before(async () => {
  checkPrerequisites();
  server = await startServer();
  api = await ApiClient.connect(server.port);
  demoRunId = (await api.request("hello", { clientName: "browser-test" })).hello.demoRunId;
  browser = await openBrowser();
  page = browser.page;
});

after(async () => {
  await browser?.close();
  api?.close();
  await server?.stop();
});

test("the page loads without console errors and shows the demo run moving, CM marker where the stream says", async () => {
  const stream = await api.subscribe(demoRunId, FRAME_RATE_HZ);
  await page.goto(server.url);
  await waitFor(async () => (await text("#connection")) === "connected", { what: "connected badge" });
  await waitFor(async () => (await page.locator("#pane-a").getAttribute("data-run-id")) === demoRunId, { what: "demo run in the main pane" });
  const [first] = await drawnAdvance("a", 0.05);
  const shotA = await snap(page.locator("#pane-a canvas.figure"), "01-demo-figure-a");
  await drawnAdvance("a", 0.3);
  const shotB = await snap(page.locator("#pane-a canvas.figure"), "01-demo-figure-b");
  assert.notDeepEqual(shotA.bytes, shotB.bytes, "the drawn figure changes between two screenshots");
  await snap(page, "01-demo-page");

  // what was drawn, frozen: a copy of the canvas and the frame it shows. Our own stream has the
  // same frames (same rate, same grid) unless one was dropped for us: then freeze a later one.
  const freeze = () => page.evaluate(() => {
    const canvas = document.querySelector("#pane-a canvas.figure");
    const copy = document.createElement("canvas");
    copy.width = canvas.width; copy.height = canvas.height;
    copy.getContext("2d").drawImage(canvas, 0, 0);
    window.__frozen = { copy, ratio: canvas.width / canvas.clientWidth };
    return { ...canvas.drawnState(), cssWidth: canvas.clientWidth, cssHeight: canvas.clientHeight };
  });
  const findFrame = (seq) => waitFor(() => stream.frames().find((f) => (f.seq ?? 0) === seq), { what: `stream frame seq ${seq}`, timeoutMs: 2000 }).catch(() => null);
  let d, frame;
  for (let attempt = 0; attempt < 5 && !frame; attempt++) { d = await freeze(); frame = await findFrame(d.seq); }
  assert.ok(frame, "the drawn frame is one of the stream's frames");
  const pixels = (points) => page.evaluate((points) => {
    const { copy, ratio } = window.__frozen;
    const ctx = copy.getContext("2d");
    return points.map(([x, y]) => Array.from(ctx.getImageData(Math.round(x * ratio), Math.round(y * ratio), 1, 1).data));
  }, points);
  assert.ok(Math.abs(frame.simTime - d.simTime) < 1e-9, "the drawn frame is the stream's frame of that time");
  // where the stream's CM must be on screen: the camera centres it, at its height above the ground line
  const cmZ = frame.cm.z ?? 0;
  const expected = { x: d.cssWidth / 2, y: d.groundY - cmZ * d.scale };
  assert.ok(expected.y > 0 && expected.y < d.cssHeight, "CM inside the canvas");
  const isCmRed = ([r, g, b]) => r > 200 && g < 90 && b < 100;
  const [q1, q2, w1, w2] = await pixels([[expected.x + 3, expected.y - 3], [expected.x - 3, expected.y + 3],
                                         [expected.x + 3, expected.y + 3], [expected.x - 3, expected.y - 3]]);
  for (const p of [q1, q2]) assert.ok(isCmRed(p), `CM marker colour at the stream's CM, got ${p}`);
  for (const p of [w1, w2]) assert.ok(!isCmRed(p), `CM marker's white quadrants at the stream's CM, got ${p}`);
  // the ground line is where the mapping puts z = 0, and a distance mark sits at each whole metre
  const [ground] = await pixels([[5, d.groundY]]);
  assert.ok(ground[0] < 140 && ground[1] < 140, `ground line at z = 0, got ${ground}`);
  const metre = Math.ceil(frame.cm.x);
  const markX = d.cssWidth / 2 + (metre - frame.cm.x) * d.scale;
  const around = await pixels([-1, -0.5, 0, 0.5, 1].map((dx) => [markX + dx, d.groundY + 6]));
  assert.ok(around.some(([r, g, b]) => r < 200 && g < 200 && b < 220), `distance mark at ${metre} m, got ${JSON.stringify(around)}`);
  assert.ok(first.steps >= 0);

  // in stance, the GRF arrow starts at the stream's stance foot and is as long as the force
  let stance, stanceFrame;
  for (let attempt = 0; attempt < 5 && !stanceFrame; attempt++) {
    stance = await waitFor(async () => { const x = await drawn("a"); return x?.grfPx && x; }, { what: "a drawn stance frame" });
    stanceFrame = await findFrame(stance.seq);
  }
  assert.ok(stanceFrame, "the drawn stance frame is one of the stream's frames");
  const arrow = { x: stance.grfPx.to.x - stance.grfPx.from.x, y: stance.grfPx.from.y - stance.grfPx.to.y };
  const force = { x: stanceFrame.grf.x ?? 0, z: stanceFrame.grf.z ?? 0 };
  assert.ok(Math.abs(Math.hypot(arrow.x, arrow.y) * stance.grfPx.newtonsPerPx - Math.hypot(force.x, force.z)) < 2, "arrow length ∝ |GRF|");
  assert.ok(Math.abs(Math.atan2(arrow.x, arrow.y) - Math.atan2(force.x, force.z)) < 1e-6, "arrow along the GRF");
  const footPx = d.cssWidth / 2 + ((stanceFrame.stanceFoot.x ?? 0) - stanceFrame.cm.x) * stance.scale;
  assert.ok(Math.abs(stance.grfPx.from.x - footPx) < 0.5 && Math.abs(stance.grfPx.from.y - stance.groundY) < 0.5, "arrow at the stance foot");
  assert.deepEqual(browser.consoleErrors, [], "no console errors");
});

test("on page load the demo pane holds the demo's past from before the page opened, drawn at its latest state, then goes on live with no gap", async () => {
  // the demo has been going a while: more than the page could have seen itself
  await waitFor(async () => (await api.getRun(demoRunId)).simTime >= 3, { what: "the demo past 3 s", timeoutMs: 20000 });
  const tab = await browser.newTab();
  const p = tab.page;
  try {
    await recordPaneChanges(p);
    const atLoad = await api.getRun(demoRunId);
    await p.goto(server.url);
    await joined("a", demoRunId, p);
    const velocity = await waitFor(async () => { const v = await plotState("a", "velocity", p); return v.last >= atLoad.simTime && v; }, { what: "the velocity plot past the time of the page load" });
    // the demo is younger than the plots' widest window (60 s): its whole past, from t = 0
    assert.equal(velocity.first, 0, `the velocity plot starts at the demo's start, not at ${velocity.first} s`);
    assert.ok(velocity.points >= Math.floor(atLoad.simTime * 100), `${velocity.points} points for the ${atLoad.simTime} s before the page opened`);
    const eri = await plotState("a", "eri", p);
    assert.ok(eri.points >= atLoad.stepCount, `an ERI point for each of the ${atLoad.stepCount} touchdowns before the page opened (${eri.points})`);
    assert.ok(eri.first < atLoad.simTime - 2, `the first ERI point (${eri.first} s) is well before the page opened (${atLoad.simTime} s)`);
    // the step before the page opened is in the table, as the server had it
    // (on a slow machine the table of the last 12 steps may have rolled past it meanwhile)
    const step = atLoad.lastStep;
    const row = p.locator(`#pane-a [data-step-table] tbody tr[data-index="${step.index ?? 0}"]`);
    if (await row.count() === 1) {
      assert.equal(await row.locator('td[data-column="eri"]').textContent(), step.eri.toFixed(3));
      assert.equal(await row.locator('td[data-column="vx_i"]').textContent(), step.vxI.toFixed(3));
    } else {
      const indices = await p.locator("#pane-a [data-step-table] tbody tr").evaluateAll((rows) => rows.map((r) => Number(r.dataset.index)));
      assert.ok(indices.length > 0 && Math.min(...indices) > (step.index ?? 0), `step ${step.index} in the table, or the table rolled past it (${indices})`);
    }
    // the runner was drawn in its latest state, not run through its past
    const drawnTimes = await p.evaluate(() => window.__drawnTimes);
    assert.ok(drawnTimes.length > 0 && Math.min(...drawnTimes) >= atLoad.simTime,
              `the first frame drawn (${drawnTimes[0]} s) is the run as it is now, not its past (the page opened at ${atLoad.simTime} s)`);
    assert.deepEqual((await p.evaluate(() => window.__history)).slice(0, 2), ["loading", "joined"], "the past was loading, then joined");
    assert.equal(await p.locator("#pane-a [data-past-note]").isVisible(), false, "the loading note is gone");
    // live from there, on the same grid: the past was every frame from seq 0, the live stream
    // goes on at the next seq, and the plot has each frame received once
    await drawnAdvance("a", 0.5, p);
    const { live, stream } = await p.evaluate(() => {  // one snapshot of both
      const box = document.querySelector('#pane-a figure[data-plot="velocity"]').dataset;
      return { live: { points: Number(box.points), last: Number(box.last) }, stream: window.__stream };
    });
    assert.ok(live.last > velocity.last);
    const end = stream.findIndex((m) => m.type === "EVENT_TYPE_HISTORY_END");
    const pastFrames = stream.slice(0, end).filter((m) => m.seq !== undefined);
    assert.ok(end > 0 && pastFrames.every((f, i) => f.seq === i), "the past: every frame from seq 0");
    const next = stream.slice(end).find((m) => m.seq !== undefined);
    assert.equal(next?.seq, pastFrames.at(-1).seq + 1, "the live stream joins at the next seq");
    const received = stream.filter((m) => m.seq !== undefined && m.simTime <= live.last + 1e-9).length;
    assert.equal(live.points, received, `a point per frame received up to ${live.last} s`);
    await snap(p.locator("#pane-a"), "01-demo-past-on-load");
    assert.deepEqual(tab.consoleErrors, [], "no console errors");
  } finally {
    await p.close();
    await page.bringToFront();  // a page in the background draws no animation frames
  }
});

test("the plots receive points and the ERI plot gains one point per step, with the stream's ERI", async () => {
  const stream = await api.subscribe(demoRunId, FRAME_RATE_HZ);
  const countsBefore = { velocity: Number(await plotData("a", "velocity", "points")), grf: Number(await plotData("a", "grf", "points")) };
  const before = JSON.parse(await plotData("a", "eri", "latest"));
  // our stream sees the touchdowns from its first frame on; the plot may hold one from before
  // it (drawn late on a busy machine): count from whichever is later
  const firstFrame = await waitFor(() => stream.frames()[0], { what: "our stream's first frame" });
  const lastBefore = Math.max(before.at(-1)[0], firstFrame.simTime ?? 0);
  // wait until our own stream has seen three touchdowns after that
  const touchdowns = () => stream.events().filter((e) => e.type === "EVENT_TYPE_TOUCHDOWN" && e.step.tTouchdown > lastBefore + 1e-12);
  await waitFor(() => touchdowns().length >= 3, { what: "three touchdowns", timeoutMs: 20000 });
  const seen = touchdowns().slice(0, 3);
  const after = await waitFor(async () => {
    const points = JSON.parse(await plotData("a", "eri", "latest"));
    return points.at(-1)[0] >= seen[2].step.tTouchdown - 1e-12 && points;
  }, { what: "ERI plot to catch up" });
  const added = after.filter(([t]) => t > lastBefore + 1e-12 && t <= seen[2].step.tTouchdown + 1e-12);
  assert.equal(added.length, 3, "one ERI point per touchdown");
  added.forEach(([t, eri], i) => {
    assert.ok(Math.abs(t - seen[i].step.tTouchdown) < 1e-9, "ERI point at the touchdown time");
    assert.ok(Math.abs(eri - seen[i].step.eri) < 1e-12, "ERI value from the stream");
  });
  const countsAfter = { velocity: Number(await plotData("a", "velocity", "points")), grf: Number(await plotData("a", "grf", "points")) };
  assert.ok(countsAfter.velocity > countsBefore.velocity, "velocity plot gains points");
  assert.ok(countsAfter.grf > countsBefore.grf || countsAfter.grf >= 300, "GRF-vs-leg-angle plot gains stance points");
  assert.ok(Number(await plotData("a", "speed", "points")) > 0, "speed plot has points");
  // hovering a plot shows the values under the cursor in its legend
  const plot = page.locator('#pane-a figure[data-plot="velocity"] .u-over');
  const box = await plot.boundingBox();
  await page.mouse.move(box.x + box.width * 0.8, box.y + box.height / 2);
  const legend = await waitFor(async () => {
    const t = await page.locator('#pane-a figure[data-plot="velocity"] .u-legend').textContent();
    return /vx:?\s*-?\d+\.\d{3} m\/s/.test(t) && t;
  }, { what: "hover values in the legend" });
  assert.match(legend, /t \(s\):?\s*\d+\.\d{3} s/);
  await snap(page.locator("#pane-a .plots"), "02-plots-hover");
  await page.mouse.move(0, 0);
});

test("the step table shows the last steps newest on top, headed with the server's units, valued as the stream's steps", async () => {
  const hello = (await api.request("hello", { clientName: "browser-test" })).hello;
  const metric = (name) => hello.stepMetrics.find((m) => m.name === name);
  assert.equal(metric("eta_measured").jsonName, "etaMeasured");
  assert.equal(metric("vx_i").unit, "m/s");
  const stream = await api.subscribe(demoRunId, FRAME_RATE_HZ);
  const table = page.locator("#pane-a [data-step-table]");
  // the headers: the viewer's labels with the units the server gave
  for (const [name, unit] of [["vx_i", "m/s"], ["theta_o", "rad"], ["t_contact", "s"], ["max_grf_leg_angle", "rad"]]) {
    assert.equal(metric(name).unit, unit);
    const header = await table.locator(`th[data-column="${name}"]`).textContent();
    assert.ok(header.trim().endsWith(` ${unit}`), `header ${header} carries ${unit}`);
    assert.equal(await table.locator(`th[data-column="${name}"]`).getAttribute("title"), metric(name).description);
  }
  const completed = () => stream.events().filter((e) => e.type === "EVENT_TYPE_STEP_COMPLETE");
  await waitFor(() => completed().length >= 3, { what: "three completed steps", timeoutMs: 20000 });
  const step = completed()[1].step;
  const row = table.locator(`tbody tr[data-index="${step.index}"]`);
  await waitFor(async () => (await row.count()) === 1 && (await row.locator('td[data-column="t_flight"]').textContent()) !== "–",
                { what: `step ${step.index} complete in the table` });
  const cell = (name) => row.locator(`td[data-column="${name}"]`).textContent();
  assert.equal(await cell("eta_measured"), step.etaMeasured.toFixed(3));
  assert.equal(await cell("vx_i"), step.vxI.toFixed(3));
  assert.equal(await cell("eri"), step.eri.toFixed(3));
  assert.equal(await cell("t_contact"), step.tContact.toFixed(3));
  assert.equal(await cell("leg"), String(step.leg ?? 0));
  // the share of the stance's ground force across the leg: a column of its own, as the stream has it
  assert.equal(metric("grf_off_axis_share").jsonName, "grfOffAxisShare");
  assert.equal(await table.locator('th[data-column="grf_off_axis_share"]').getAttribute("title"), metric("grf_off_axis_share").description);
  assert.ok(step.grfOffAxisShare > 0 && step.grfOffAxisShare < 0.2, `off-axis share ${step.grfOffAxisShare}`);
  assert.equal(await cell("grf_off_axis_share"), step.grfOffAxisShare.toFixed(3));
  assert.ok(step.etaMeasured > 0.7 && step.etaMeasured < 1.05, `eta measured ${step.etaMeasured}`);
  // newest on top, every step the pane has seen
  const indices = (await table.locator("tbody tr").evaluateAll((rows) => rows.map((r) => Number(r.dataset.index))));
  assert.ok(indices.length >= 3, `${indices.length} rows`);
  assert.deepEqual(indices, [...indices].sort((x, y) => y - x), "newest step first");
  await snap(table, "02-step-table");
});

let createdRunId;

test("starting a run from the form creates it on the server with the chosen scenario, parameters and pacing", async () => {
  await page.selectOption("#start-form select[name=scenario]", "steady");
  await page.locator("#start-form details.params summary").click();
  // first a refused value: the server's message shows by the field
  await page.fill('#start-form .param-row[data-key="stance_force"] input', "100");
  await page.click("#start-form button[type=submit]");
  const refused = page.locator('#start-form .param-row[data-key="stance_force"] .field-note');
  await waitFor(async () => /stance_force/.test(await refused.textContent()), { what: "refusal by the field" });
  assert.match(await text("#start-form .form-status"), /refused/);
  await snap(page.locator("#start-form"), "03-form-refused");

  await page.fill('#start-form .param-row[data-key="stance_force"] input', "1500");
  await page.selectOption('#start-form .param-row[data-key="controller"] select', "regulated");
  await page.selectOption("#start-form select[name=pacing]", "PACING_MULTIPLE");
  await page.fill("#start-form input[name=speed]", "2");
  await page.click("#start-form button[type=submit]");
  const status = await waitFor(async () => { const t = await text("#start-form .form-status"); return /started r\d+/.test(t) && t; }, { what: "started" });
  createdRunId = /started (r\d+)/.exec(status)[1];
  const run = await api.getRun(createdRunId);
  assert.equal(run.scenario, "steady");
  assert.equal(run.pacing, "PACING_MULTIPLE");
  assert.equal(run.speed, 2);
  assert.equal(paramValue(run, "stance_force"), 1500);
  assert.equal(paramValue(run, "controller"), "regulated");
  assert.equal(await page.locator("#pane-a").getAttribute("data-run-id"), createdRunId, "the new run opens in the main pane");
  await drawnAdvance("a", 0.5);
  await waitFor(async () => (await page.locator(`#runs tr[data-run-id="${createdRunId}"]`).count()) === 1, { what: "run in the list" });
  assert.match(await page.locator(`#runs tr[data-run-id="${createdRunId}"]`).textContent(), /steady.*running/);
  await snap(page, "03-new-run");
});

test("moving the R slider changes R on the server and the plots mark it; an out-of-range value shows the error", async () => {
  const stream = await api.subscribe(createdRunId, 10);
  const row = page.locator('#pane-a .steer-row[data-key="stance_force"]');
  await row.locator('input[type="range"]').fill("1600");
  await waitFor(async () => /✓/.test(await row.locator(".field-note").textContent()), { what: "acknowledgement" });
  assert.equal(paramValue(await api.getRun(createdRunId), "stance_force"), 1600, "R changed on the server");
  const change = await waitFor(() => stream.events().find((e) => e.type === "EVENT_TYPE_PARAM_CHANGE" && e.key === "stance_force"), { what: "param change event" });
  assert.equal(change.value, 1600);
  const note = await row.locator(".field-note").textContent();
  assert.match(note, new RegExp(`t = ${change.simTime.toFixed(3)} s`), "the acknowledgement gives the time it took effect");
  const marks = await waitFor(async () => { const m = JSON.parse((await plotData("a", "velocity", "mark-times")) || "[]"); return m.length && m; }, { what: "plot mark" });
  assert.ok(marks.some((t) => Math.abs(t - change.simTime) < 1e-9), "the plot marks the change at its simulated time");
  await sleep(300);
  await snap(page.locator("#pane-a .plots"), "04-plots-marked");

  const field = row.locator('input[type="number"]');
  await field.fill("99999");
  await field.press("Enter");
  await waitFor(async () => (await row.getAttribute("class")).includes("refused"), { what: "refusal" });
  const message = await row.locator(".field-note").textContent();
  assert.match(message, /stance_force.*99999.*outside/, `the server's message by the field: ${message}`);
  assert.equal(paramValue(await api.getRun(createdRunId), "stance_force"), 1600, "a refused value changes nothing");
  // the field goes back to the run's value: the message says so, and the field is not left marked wrong
  assert.equal(await field.inputValue(), "1600", "the field shows the run's value again");
  assert.match(message, /still 1600 N/);
  assert.match(await row.getAttribute("class"), /reverted/);
  assert.notEqual(await field.evaluate((e) => getComputedStyle(e).borderColor), "rgb(198, 40, 40)", "no red border on the reverted field");
  await snap(row, "04-slider-refused");
});

test("pause, step, resume, stop from the buttons act on the server; downloads answer", async () => {
  await page.click('#pane-a button[data-action="pause"]');
  await waitFor(async () => (await api.getRun(createdRunId)).status === "RUN_STATUS_PAUSED", { what: "paused" });
  await waitFor(async () => (await page.locator("#pane-a").getAttribute("data-status")) === "paused", { what: "paused shown" });
  const t0 = (await api.getRun(createdRunId)).simTime;
  await page.fill("#pane-a input.ticks", "25");
  await page.click('#pane-a button[data-action="step"]');
  await waitFor(async () => Math.abs((await api.getRun(createdRunId)).simTime - (t0 + 0.025)) < 1e-9, { what: "25 ticks stepped" });
  await page.click('#pane-a button[data-action="resume"]');
  await waitFor(async () => (await api.getRun(createdRunId)).status === "RUN_STATUS_RUNNING", { what: "resumed" });
  // running: one Pause/Resume button that says Pause; single-step greyed out
  await waitFor(async () => (await page.locator("#pane-a button.pause-toggle").textContent()) === "Pause", { what: "the toggle back to Pause" });
  assert.equal(await page.locator('#pane-a button[data-action="resume"]').count(), 0, "no Resume while running");
  assert.equal(await page.locator('#pane-a button[data-action="step"]').isDisabled(), true, "no single step while running");
  await page.click('#pane-a button[data-action="reset"]');
  await waitFor(async () => (await api.getRun(createdRunId)).simTime < 1, { what: "reset to t = 0" });
  await waitFor(async () => { const d = await drawn("a"); return d && d.simTime < 1; }, { what: "the pane to show the reset run" });
  // the plots redraw on the next animation frame after the reset event
  await waitFor(async () => JSON.parse((await plotData("a", "velocity", "mark-times")) || "[]").length === 0,
    { what: "a reset to forget the live changes and their marks" });
  const csvHref = await page.locator('#pane-a a[data-download="csv"]').getAttribute("href");
  const summaryHref = await page.locator('#pane-a a[data-download="summary"]').getAttribute("href");
  const csv = await page.request.get(new URL(csvHref, server.url).href);
  assert.equal(csv.status(), 200);
  const lines = (await csv.text()).trim().split("\n");
  assert.ok(lines.length > 100 && lines[0].includes(","), "CSV has a header and rows");
  const summary = await page.request.get(new URL(summaryHref, server.url).href);
  assert.equal(summary.status(), 200);
  assert.equal(typeof (await summary.json()), "object");
});

test("speed during an acceleration: the speed plot follows the target from 3 to 4 m/s", async () => {
  await page.selectOption("#start-form select[name=scenario]", "accelerate");
  await page.fill('#start-form .param-row[data-key="stance_force"] input', "");
  await page.selectOption('#start-form .param-row[data-key="controller"] select', "regulated");
  await page.selectOption("#start-form select[name=pacing]", "PACING_MULTIPLE");
  await page.fill("#start-form input[name=speed]", "20");
  await page.click("#start-form button[type=submit]");
  const status = await waitFor(async () => { const t = await text("#start-form .form-status"); return /started r\d+ \(accelerate\)/.test(t) && t; }, { what: "started" });
  const runId = /started (r\d+)/.exec(status)[1];
  await waitFor(async () => (await page.locator("#pane-a").getAttribute("data-status")) === "finished", { what: "the 40 s run to finish", timeoutMs: 30000 });
  await waitFor(async () => JSON.parse(await plotData("a", "speed", "latest")).at(-1)[0] > 39, { what: "speed plot to reach the end" });
  const speed = JSON.parse(await plotData("a", "speed", "latest"));
  const at = (from, to) => speed.filter(([t]) => t >= from && t <= to);
  const mean = (rows, i) => rows.reduce((sum, r) => sum + r[i], 0) / rows.length;
  assert.ok(Math.abs(mean(at(1.5, 4), 1) - 3) < 0.3, `about 3 m/s before the step (${mean(at(1.5, 4), 1)})`);
  assert.ok(Math.abs(mean(at(30, 40), 1) - 4) < 0.3, `about 4 m/s at the end (${mean(at(30, 40), 1)})`);
  assert.equal(at(1.5, 3.9).at(-1)[2], 3, "target 3 m/s before 4 s");
  assert.equal(at(30, 40).at(-1)[2], 4, "target 4 m/s after");
  const marks = JSON.parse(await plotData("a", "velocity", "mark-times"));
  assert.ok(marks.includes(4), "the scenario's change at 4 s is marked");
  assert.match(await text('#pane-a [data-field="status"]'), /finished/);
  // the scenario raises R by 5 % every 2 s from 4 s to 18 s: from its own 1400 N, as the R field was left blank
  const finished = await api.getRun(runId);
  assert.ok(Math.abs(paramValue(finished, "stance_force") - 1400 * 1.05 ** 7) < 1e-6, `R ends at 1400 N × 1.05^7 (${paramValue(finished, "stance_force")})`);
  assert.equal(paramValue(finished, "controller"), "regulated");
  await sleep(300);
  await snap(page.locator("#pane-a"), "05-acceleration");
});

test("a run that falls shows its status and the fall reason the server gives", async () => {
  await page.selectOption("#start-form select[name=scenario]", "steady");
  await page.fill('#start-form .param-row[data-key="stance_force"] input', "");
  await page.selectOption('#start-form .param-row[data-key="controller"] select', "paper");
  await page.fill('#start-form .param-row[data-key="swing_back"] input', "0");
  // real time: an as-fast-as-possible run outruns any reader by design (its stream skips frames
  // and counts them as missed), and this test counts every frame
  await page.selectOption("#start-form select[name=pacing]", "PACING_REALTIME");
  await page.selectOption("#start-form select[name=target]", "a");
  await page.click("#start-form button[type=submit]");
  const status = await waitFor(async () => { const t = await text("#start-form .form-status"); return /started r\d+/.test(t) && t; }, { what: "started" });
  const runId = /started (r\d+)/.exec(status)[1];
  await page.fill('#start-form .param-row[data-key="swing_back"] input', "");
  const run = await waitFor(async () => { const r = await api.getRun(runId); return r.status === "RUN_STATUS_FALLEN" && r; }, { what: "the run to fall", timeoutMs: 30000 });
  assert.ok(run.outcome.length > 0);
  await waitFor(async () => (await page.locator("#pane-a").getAttribute("data-status")) === "fallen", { what: "fallen shown" });
  assert.equal(await text('#pane-a [data-field="outcome"]'), `fell: ${run.outcome}`);
  assert.match(await text('#pane-a [data-field="status"]'), /fallen/);
  // the fall said plainly, with nothing about frames skipped beside it
  // (the status may be shown from the run list's refresh before the fall's event is in)
  const fell = await waitFor(async () => { const m = await text("#pane-a .pane-message"); return /fell/.test(m) && m; }, { what: "the fall said" });
  assert.match(fell, /^The runner fell at t = [\d.]+ s: \w+\.$/);
  // the page subscribed before the run began, so it has the whole (short) run
  const velocity = Number(await plotData("a", "velocity", "points"));
  assert.ok(velocity >= Math.floor(run.simTime * 100) - 1, `every frame of the fallen run plotted (${velocity} for ${run.simTime} s)`);
  await snap(page.locator("#pane-a"), "05-fallen");
});

test("the ground is drawn as the run's profile with the camera on it, and a sliding foot is ringed", async () => {
  const start = async (scenario, controller, friction, pacing, speed) => {
    await page.selectOption("#start-form select[name=scenario]", scenario);
    if (!(await page.locator("#start-form details.params").evaluate((d) => d.open))) await page.locator("#start-form details.params summary").click();
    await page.selectOption('#start-form .param-row[data-key="controller"] select', controller);
    await page.fill('#start-form .param-row[data-key="friction_coefficient"] input', friction);
    await page.selectOption("#start-form select[name=pacing]", pacing);
    if (speed) await page.fill("#start-form input[name=speed]", speed);
    await page.selectOption("#start-form select[name=target]", "a");
    const before = await text("#start-form .form-status");
    await page.click("#start-form button[type=submit]");
    const status = await waitFor(async () => { const t = await text("#start-form .form-status"); return t !== before && /started (r\d+)/.exec(t); }, { what: "started" });
    await joined("a", status[1]);
    return status[1];
  };
  // a 5 % grade from x = 5 m: two vertices; past them the drawn ground under the CM is the grade's
  const uphill = await start("uphill", "regulated", "inf", "PACING_MULTIPLE", "4");
  const info = await api.getRun(uphill);
  assert.equal(paramValue(info, "terrain"), "grade");
  assert.equal((info.terrain || []).length, 2, "the run's profile comes with it");
  const climbing = await waitFor(async () => { const d = await drawn("a"); return d && d.cm.x > 9 && d; }, { what: "the runner past x = 9 m", timeoutMs: 20000 });
  assert.equal(climbing.terrainVertices, 2);
  assert.ok(Math.abs(climbing.cameraZ - 0.05 * (climbing.cm.x - 5)) < 1e-9, `camera on the grade: ${climbing.cameraZ} at x = ${climbing.cm.x}`);
  assert.ok(Math.abs(climbing.groundPx.y - climbing.groundY) < 1e-6, "the ground under the CM stays where the flat ground would be drawn");
  await snap(page.locator("#pane-a"), "05-uphill");
  await api.request("controlRun", { runId: uphill, action: "CONTROL_ACTION_STOP" });
  // the literal rules on little friction slide every few steps: the drawing rings the foot
  const slippery = await start("steady", "paper", "0.25", "PACING_REALTIME");
  const sliding = await waitFor(async () => { const d = await drawn("a"); return d && d.slipPx && d; }, { what: "a sliding foot drawn", timeoutMs: 20000, intervalMs: 5 });
  assert.ok([1, -1].includes(sliding.slipPx.direction));
  assert.equal(sliding.terrainVertices, 0, "flat ground: no profile");
  await snap(page.locator("#pane-a"), "05-slipping");
  await api.request("controlRun", { runId: slippery, action: "CONTROL_ACTION_STOP" });
  await page.fill('#start-form .param-row[data-key="friction_coefficient"] input', "");
  await page.selectOption("#start-form select[name=scenario]", "steady");
});

test("a finished run, opened from the list or loaded from its address, shows its whole past: plots over 0–3 s and its steps", async () => {
  const created = await api.request("createRun", { scenario: "steady", durationS: 3, pacing: "PACING_AS_FAST_AS_POSSIBLE" });
  const runId = created.runCreated.run.runId;
  const run = await waitFor(async () => { const r = await api.getRun(runId); return r.status === "RUN_STATUS_FINISHED" && r; }, { what: "the 3 s run to finish" });
  assert.ok(Math.abs(run.simTime - 3) < 1e-9);
  // what the server replays of it, as a script sees it
  const past = await api.subscribe(runId, FRAME_RATE_HZ, { fromSimTime: 0 });
  await waitFor(() => past.events().some((e) => e.type === "EVENT_TYPE_HISTORY_END"), { what: "the script's replay" });
  const touchdowns = past.events().filter((e) => e.type === "EVENT_TYPE_TOUCHDOWN");
  const completed = past.events().filter((e) => e.type === "EVENT_TYPE_STEP_COMPLETE");
  assert.ok(touchdowns.length >= 5 && completed.length >= 4, `${touchdowns.length} touchdowns, ${completed.length} completed steps in 3 s`);

  const shown = async (how, on) => {
    await joined("a", runId, on);
    const pane = on.locator("#pane-a");
    const velocity = await waitFor(async () => { const v = await plotState("a", "velocity", on); return v.last >= 3 - 1e-9 && v; }, { what: `the whole run plotted (${how})` });
    assert.equal(velocity.first, 0, `${how}: the velocity plot starts at t = 0`);
    assert.ok(Math.abs(velocity.last - 3) < 1e-9, `${how}: and ends at the run's end, 3 s (${velocity.last})`);
    assert.equal(velocity.points, past.frames().length, `${how}: every frame of the 10 ms grid (${past.frames().length})`);
    assert.ok(velocity.points >= 300, `${how}: ${velocity.points} points, not one`);
    assert.ok((await plotState("a", "grf", on)).points > 50, `${how}: the GRF plot holds the stances`);
    const eri = await plotHook("a", "eri", "latest", on);
    assert.deepEqual(eri, touchdowns.map((e) => [e.step.tTouchdown, e.step.eri]).slice(-40), `${how}: one ERI point per touchdown, the server's`);
    assert.equal(Number(await pane.locator('figure[data-plot="speed"]').getAttribute("data-points")), touchdowns.length - 1, `${how}: a stride speed per stride`);
    const table = pane.locator("[data-step-table]");
    const indices = await table.locator("tbody tr").evaluateAll((rows) => rows.map((r) => Number(r.dataset.index)));
    const expected = touchdowns.map((e) => e.step.index ?? 0).reverse();
    assert.deepEqual(indices, expected, `${how}: every step of the run, newest on top`);
    const step = completed.at(-1).step;
    const cell = (name) => table.locator(`tbody tr[data-index="${step.index}"] td[data-column="${name}"]`).textContent();
    assert.equal(await cell("t_flight"), step.tFlight.toFixed(3), `${how}: a completed step's flight time`);
    assert.equal(await cell("eta_measured"), step.etaMeasured.toFixed(3));
    const d = await waitFor(() => drawn("a", on), { what: "the runner drawn" });
    assert.ok(Math.abs(d.simTime - 3) < 1e-9, `${how}: the runner drawn as the run ended (${d.simTime} s)`);
    assert.match(await pane.locator('[data-field="status"]').textContent(), /finished/);
    assert.equal(await pane.locator("[data-past-note]").isVisible(), false);
  };
  await waitFor(async () => (await page.locator(`#runs tr[data-run-id="${runId}"]`).count()) === 1, { what: "the run in the list" });
  await page.locator(`#runs tr[data-run-id="${runId}"] button[data-open="a"]`).click();
  await shown("opened from the list", page);
  await snap(page.locator("#pane-a"), "05-finished-run-past");
  await waitFor(() => new URL(page.url()).searchParams.get("run") === runId, { what: "the address to name the run" });
  // the page's address loaded again, in a tab of its own (this page's form stays as the later tests expect it)
  const tab = await browser.newTab();
  try {
    await tab.page.goto(page.url());
    await shown("loaded again from its address", tab.page);
    assert.deepEqual(tab.consoleErrors, [], "no console errors");
  } finally {
    await tab.page.close();
    await page.bringToFront();  // a page in the background draws no animation frames
  }
});

test("a finished run with changes, opened afterwards, marks them; a stride's target speed is drawn only where the replay says what it was", async () => {
  const created = await api.request("createRun", { scenario: "accelerate", pacing: "PACING_AS_FAST_AS_POSSIBLE", params: [{ key: "controller", text: "regulated" }] });
  const runId = created.runCreated.run.runId;
  await waitFor(async () => (await api.getRun(runId)).status === "RUN_STATUS_FINISHED", { what: "the 40 s run to finish" });
  await waitFor(async () => (await page.locator(`#runs tr[data-run-id="${runId}"]`).count()) === 1, { what: "the run in the list" });
  await page.locator(`#runs tr[data-run-id="${runId}"] button[data-open="a"]`).click();
  await joined("a", runId);
  const speed = await waitFor(async () => { const s = JSON.parse(await plotData("a", "speed", "latest")); return s.at(-1)?.[0] > 39 && s; }, { what: "the speed plot to the run's end" });
  const marks = JSON.parse(await plotData("a", "velocity", "mark-times"));
  for (const t of [4, 6, 18]) assert.ok(marks.includes(t), `the scenario's change at ${t} s is marked (${marks})`);
  // the stream says what a setting became, not what it was: before the change of the target at
  // 4 s (from 3 to 4 m/s) the pane does not know it, and draws none
  const before = speed.filter(([t]) => t < 4), after = speed.filter(([t]) => t >= 4);
  assert.ok(before.length >= 5 && before.every(([, , target]) => target === null), `no target before 4 s: ${JSON.stringify(before.slice(0, 3))}`);
  assert.ok(after.length > 50 && after.every(([, , target]) => target === 4), "4 m/s from 4 s on");
  const late = after.filter(([t]) => t >= 30);
  assert.ok(Math.abs(late.reduce((sum, [, v]) => sum + v, 0) / late.length - 4) < 0.3, "about 4 m/s at the end");
});

test("a paused run opened mid-way shows its past up to where it stands; stopped, it stays shown", async () => {
  const created = await api.request("createRun", { scenario: "steady", durationS: 0, pacing: "PACING_REALTIME" });
  const runId = created.runCreated.run.runId;
  await waitFor(async () => (await api.getRun(runId)).simTime >= 1.5, { what: "the run past 1.5 s" });
  const paused = (await api.request("controlRun", { runId, action: "CONTROL_ACTION_PAUSE" })).controlled.run;
  assert.equal(paused.status, "RUN_STATUS_PAUSED");
  const pausedAt = paused.simTime;
  await waitFor(async () => (await page.locator(`#runs tr[data-run-id="${runId}"]`).count()) === 1, { what: "the run in the list" });
  await page.locator(`#runs tr[data-run-id="${runId}"] button[data-open="b"]`).click();
  await joined("b", runId);
  const grid = Math.floor(Math.round(pausedAt * 1000) / 10);  // the last frame of the 10 ms grid
  const velocity = await waitFor(async () => { const v = await plotState("b", "velocity"); return v.points === grid + 1 && v; }, { what: "the paused run's past plotted" });
  assert.equal(velocity.first, 0);
  assert.ok(Math.abs(velocity.last - grid * 0.01) < 1e-9, `up to ${velocity.last} s, the last grid frame before the pause at ${pausedAt} s`);
  assert.ok(Number(await plotData("b", "eri", "points")) >= 3, "its touchdowns");
  assert.ok(Number(await page.locator("#pane-b [data-step-table]").getAttribute("data-rows")) >= 3, "its steps");
  assert.ok(Math.abs((await drawn("b")).simTime - velocity.last) < 1e-9, "the runner where the past ends");
  await waitFor(async () => (await page.locator("#pane-b").getAttribute("data-status")) === "paused", { what: "paused shown" });
  await api.request("controlRun", { runId, action: "CONTROL_ACTION_STOP" });
  await waitFor(async () => (await page.locator("#pane-b").getAttribute("data-status")) === "stopped", { what: "stopped shown" });
  // stopped between two frames of the grid, the run sends its end state as one frame more (on
  // the grid, the server sends its last frame again: the pane plots it once)
  const offGrid = Math.round(pausedAt * 1000) % 10 !== 0;
  const stopped = await waitFor(async () => { const v = await plotState("b", "velocity"); return Math.abs(v.last - pausedAt) < 1e-9 && v; }, { what: "the end state plotted" });
  assert.equal(stopped.points, grid + 1 + (offGrid ? 1 : 0), "what was shown stays, with the end state");
  await page.locator("#pane-b button.close").click();
});

test("an articulated run is drawn with its knees where the stream puts them; a telescoping one has none", async () => {
  const created = await api.request("createRun", { scenario: "steady", durationS: 0, pacing: "PACING_REALTIME", params: [
    { key: "model", text: "articulated" }, { key: "length_kp", number: 20000 }, { key: "length_kd", number: 600 },
    { key: "touchdown_length", number: 0.78 }] });
  const runId = created.runCreated.run.runId;
  // the stream itself: every frame of an articulated run carries both knees
  const sub = await api.subscribe(runId, FRAME_RATE_HZ);
  const frame = await waitFor(() => sub.frames().find((f) => f.simTime > 0.2), { what: "a frame of the articulated run" });
  assert.equal(frame.knee?.length, 2, "the frame carries two knees");
  for (const k of frame.knee) {
    // a knee sits between the hip and the ground, within a thigh's length of the hip
    assert.ok(k.z < frame.hip.z && k.z > 0, `knee height ${k.z} m between the ground and the hip (${frame.hip.z} m)`);
    assert.ok(Math.hypot(k.x - frame.hip.x, k.z - frame.hip.z) < 0.5, "within a thigh of the hip");
  }
  await api.request("unsubscribe", { subscriptionId: sub.id });
  await waitFor(async () => (await page.locator(`#runs tr[data-run-id="${runId}"]`).count()) === 1, { what: "the run in the list" });
  await page.locator(`#runs tr[data-run-id="${runId}"] button[data-open="b"]`).click();
  await joined("b", runId);
  const d = await waitFor(async () => { const x = await drawn("b"); return x?.kneesPx && x; }, { what: "knees drawn in pane b" });
  for (const k of d.kneesPx) {
    assert.ok(Number.isFinite(k.x) && Number.isFinite(k.y), "a knee drawn at a point of the canvas");
    assert.ok(k.y > d.cmPx.y && k.y < d.groundY, `the knee drawn below the CM (${d.cmPx.y} px) and above the ground (${d.groundY} px): ${k.y} px`);
  }
  await snap(page.locator("#pane-b canvas.figure"), "07-articulated-knees");
  assert.equal((await drawn("a"))?.kneesPx ?? null, null, "the telescoping run in pane a has no knees");
  await api.request("controlRun", { runId, action: "CONTROL_ACTION_STOP" });
  await page.locator("#pane-b button.close").click();
});

test("two runs side by side each update (R = 1400 N against R = 1750 N)", async () => {
  for (const [force, target] of [["1400", "a"], ["1750", "b"]]) {
    await page.selectOption("#start-form select[name=scenario]", "steady");
    await page.fill('#start-form .param-row[data-key="stance_force"] input', force);
    await page.selectOption('#start-form .param-row[data-key="controller"] select', "regulated");
    await page.selectOption("#start-form select[name=pacing]", "PACING_REALTIME");
    await page.selectOption("#start-form select[name=target]", target);
    await page.click("#start-form button[type=submit]");
    await waitFor(async () => new RegExp(`started r\\d+`).test(await text("#start-form .form-status")) &&
      (await page.locator(`#pane-${target}`).getAttribute("data-run-id")) === /started (r\d+)/.exec(await text("#start-form .form-status"))[1],
      { what: `run with R = ${force} in pane ${target}` });
  }
  const ids = { a: await page.locator("#pane-a").getAttribute("data-run-id"), b: await page.locator("#pane-b").getAttribute("data-run-id") };
  assert.notEqual(ids.a, ids.b);
  assert.equal(paramValue(await api.getRun(ids.a), "stance_force"), 1400);
  assert.equal(paramValue(await api.getRun(ids.b), "stance_force"), 1750);
  assert.equal(await text('#pane-a [data-field="stance_force"]'), "1400 N");
  assert.equal(await text('#pane-a [data-field="outcome"]'), "–", "nothing of the previous (fallen) run is left on the pane");
  assert.equal(await text('#pane-b [data-field="stance_force"]'), "1750 N");
  const [a0, a1] = await drawnAdvance("a", 1.0);
  const [b0, b1] = await drawnAdvance("b", 1.0);
  assert.ok(a1.simTime > a0.simTime && b1.simTime > b0.simTime);
  assert.ok(Number(await plotData("b", "velocity", "points")) > 50, "the compared run's plots fill too");
  await sleep(500);
  await page.evaluate(() => window.scrollTo(0, 0));
  await snap(page, "06-side-by-side");
});

test("a link naming two runs (?run=…&compare=…) opens them side by side", async () => {
  const ids = [];
  for (const force of [1400, 1750]) {
    const reply = await api.request("createRun", { scenario: "steady", params: [{ key: "stance_force", number: force }, { key: "controller", text: "regulated" }] });
    ids.push(reply.runCreated.run.runId);
  }
  await page.goto(`${server.url}?run=${ids[0]}&compare=${ids[1]}`);
  await waitFor(async () => (await page.locator("#pane-a").getAttribute("data-run-id")) === ids[0] &&
                            (await page.locator("#pane-b").getAttribute("data-run-id")) === ids[1], { what: "both runs open" });
  await drawnAdvance("a", 0.3);
  await drawnAdvance("b", 0.3);
  // opening another run from the list updates the address
  await page.locator(`#runs tr[data-run-id="${demoRunId}"] button[data-open="b"]`).click();
  await waitFor(async () => new URL(page.url()).searchParams.get("compare") === demoRunId, { what: "address follows the compared run" });
  assert.equal(new URL(page.url()).searchParams.get("run"), ids[0]);
});

test("the page works on a narrow window", async () => {
  await page.setViewportSize({ width: 390, height: 900 });
  await sleep(600);
  const overflow = await page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
  assert.ok(overflow <= 1, `no horizontal scrolling (overflow ${overflow} px)`);
  await drawnAdvance("a", 0.2);
  await page.evaluate(() => window.scrollTo(0, 0));
  await snap(page, "07-narrow-top");
  await snap(page, "07-narrow", { fullPage: true });
  await page.setViewportSize({ width: 1400, height: 1000 });
});

test("after the server restarts, the page reconnects and shows the new server's demo run", async () => {
  const port = server.port;
  api.close();
  await server.stop();
  await waitFor(async () => (await text("#connection")) === "reconnecting", { what: "reconnecting badge" });
  await snap(page, "08-server-down");
  server = await startServer({ port });
  api = await ApiClient.connect(server.port);
  const demo = (await api.request("hello", {})).hello.demoRunId;
  await waitFor(async () => (await text("#connection")) === "connected", { what: "reconnected", timeoutMs: 20000 });
  await waitFor(async () => (await page.locator("#pane-a").getAttribute("data-run-id")) === demo, { what: "demo run after restart" });
  const before = await drawn("a");
  await waitFor(async () => { const d = await drawn("a"); return d && d.simTime !== before?.simTime && d.simTime > 0.3; }, { what: "drawing the new stream", timeoutMs: 20000 });
  assert.match(await text("#pane-a .pane-message"), /server restarted: the run r\d+ this pane showed was its previous start's, and this server has no run r\d+; showing this server's demo run/);
  // the compared pane showed the old server's demo run: with the main pane fallen back to the new
  // server's demo, both would show the same run, so the compare pane closes, saying so
  await waitFor(async () => (await page.locator("#pane-b").count()) === 0, { what: "the compare pane closed" });
  assert.match(await text("#pane-a .pane-message"), /compare pane showed the same run and is closed/);
  assert.equal(new URL(page.url()).searchParams.get("compare"), null, "the address names no compared run");
  await snap(page, "08-reconnected");
  // (a download that was in flight as the server stopped is answered 503: it is shutting down)
  const unexpected = browser.consoleErrors.filter((m) => !/WebSocket connection to .* failed|ERR_CONNECTION_REFUSED|status of 503/.test(m));
  assert.deepEqual(unexpected, [], "only the expected connection failures were logged while the server was down");
});

describe("a restarted server whose run ids name other runs", () => {
  test("a reload after the server restarted does not re-attach a pane to another run with its run's id, and says so", async () => {
    let srv = await startServer();
    let srvApi = await ApiClient.connect(srv.port);
    const viewer = await openBrowser();
    try {
      const p = viewer.page;
      const first = (await srvApi.request("hello", {})).hello;
      const mine = (await srvApi.request("createRun", { scenario: "steady", durationS: 0 })).runCreated.run;
      assert.equal(mine.serverInstanceId, first.serverInstanceId);
      await p.goto(`${srv.url}?run=${mine.runId}`);
      await joined("a", mine.runId, p);
      // the tab goes elsewhere; the server restarts on the same port and gives the id to another run
      await p.goto("about:blank");
      const port = srv.port;
      srvApi.close();
      await srv.stop();
      srv = await startServer({ port });
      srvApi = await ApiClient.connect(srv.port);
      const second = (await srvApi.request("hello", {})).hello;
      assert.notEqual(second.serverInstanceId, first.serverInstanceId, "a new start, a new instance id");
      const other = (await srvApi.request("createRun", { scenario: "steady", durationS: 0, params: [{ key: "stance_force", number: 1700 }] })).runCreated.run;
      assert.equal(other.runId, mine.runId, "the restarted server reuses the run id");
      // back in the same tab (its session storage kept), at the address naming the run
      await p.goto(`${srv.url}?run=${mine.runId}`);
      await joined("a", second.demoRunId, p);
      assert.match(await p.locator("#pane-a .pane-message").textContent(),
                   new RegExp(`server restarted: the run ${mine.runId} this pane showed was its previous start's, and this server's ${mine.runId} is another run \\(not opened\\)`));
      assert.match(await p.locator("#server-messages").textContent(), /server restarted since this page last talked to it/);
      assert.equal((await srvApi.getRun(other.runId)).subscribers ?? 0, 0, "nothing subscribed to the other run");
      assert.equal(new URL(p.url()).searchParams.get("run"), second.demoRunId, "the address names what is shown");
      // a plain reload now re-attaches to what the pane shows
      await p.reload();
      await joined("a", second.demoRunId, p);
      assert.doesNotMatch(await p.locator("#pane-a .pane-message").textContent(), /restarted/);
      assert.deepEqual(viewer.consoleErrors, []);
    } finally {
      await viewer.close();
      srvApi.close();
      await srv.stop();
    }
  });
});

describe("a server that needs an access token", () => {
  // every kind of character the server allows in a token (A-Z a-z 0-9 . _ ~ -)
  const TOKEN = "K3y.for_the~run-42";
  // what Chromium logs, by design, when the server refuses the page
  const refusalLogged = /status of 401|WebSocket connection to .* failed/;
  let secured, securedApi, securedDemo, viewer, formTab;
  const badge = (on) => on.locator("#connection").textContent();
  const connectedTo = async (on, runId) => {
    await waitFor(async () => (await badge(on)) === "connected", { what: "connected badge" });
    await waitFor(async () => (await on.locator("#pane-a").getAttribute("data-run-id")) === runId, { what: `${runId} in the main pane` });
  };

  before(async () => {
    secured = await startServer({ args: ["--token", TOKEN] });
    securedApi = await ApiClient.connect(secured.port, { token: TOKEN });
    securedDemo = (await securedApi.request("hello", { clientName: "browser-test" })).hello.demoRunId;
    assert.ok(securedDemo, "the secured server has a demo run");
    viewer = await openBrowser();
  });

  after(async () => {
    await viewer?.close();
    securedApi?.close();
    await secured?.stop();
  });

  test("opening /?token=… connects and streams, takes the token out of the address and puts it on the downloads", async () => {
    const tab = await viewer.newTab();
    try {
      const p = tab.page;
      const sockets = [];
      p.on("websocket", (ws) => sockets.push(ws.url()));
      await p.goto(`${secured.url}?run=${securedDemo}&token=${encodeURIComponent(TOKEN)}`);
      await connectedTo(p, securedDemo);
      await drawnAdvance("a", 0.3, p);
      const address = new URL(p.url());
      assert.equal(address.searchParams.has("token"), false, `no token in the address bar: ${p.url()}`);
      assert.ok(!p.url().includes("K3y"), `no token in the address bar: ${p.url()}`);
      assert.equal(address.searchParams.get("run"), securedDemo, "the other parameters stay");
      assert.ok(sockets.length > 0 && sockets.every((u) => !u.includes("token")),
                `the WebSocket's address carries no token (it went as a subprotocol): ${sockets}`);
      assert.equal(await p.locator("#token-form").isVisible(), false, "no token form");

      for (const kind of ["csv", "summary"]) {
        const href = new URL(await p.locator(`#pane-a a[data-download="${kind}"]`).getAttribute("href"), secured.url);
        assert.equal(href.searchParams.get("token"), TOKEN, `the ${kind} link carries the token`);
        const response = await p.request.get(href.href);
        assert.equal(response.status(), 200, `${kind} download with the token`);
        if (kind === "csv") {
          const lines = (await response.text()).trim().split("\n");
          assert.ok(lines.length > 10 && lines[0].includes(","), "CSV has a header and rows");
        }
        const bare = await fetch(new URL(href.pathname, secured.url));
        assert.equal(bare.status, 401, `${kind} download without the token is refused`);
      }

      // a reload finds the token in this tab's storage
      await p.reload();
      await connectedTo(p, securedDemo);
      await drawnAdvance("a", 0.2, p);
      assert.equal(new URL(p.url()).searchParams.has("token"), false);
      await snap(p, "09-token-from-address");
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      await tab.page.close();
    }
  });

  test("opening / without a token asks for one; a wrong token is refused, the right one connects and streams", async () => {
    // a new tab: nothing in its sessionStorage
    formTab = await viewer.newTab();
    const p = formTab.page;
    const sockets = [];
    p.on("websocket", (ws) => sockets.push(ws.url()));
    await p.goto(secured.url);
    const form = p.locator("#token-form");
    await waitFor(() => form.isVisible(), { what: "the token form" });
    assert.match(await form.textContent(), /This server needs an access token/);
    assert.doesNotMatch(await form.textContent(), /refused/);
    assert.equal(await badge(p), "token needed");
    const input = form.getByLabel("Access token");
    assert.equal(await input.getAttribute("type"), "password", "the token is typed into a password field");
    const connect = form.getByRole("button", { name: "Connect" });
    assert.equal(await p.getByRole("form", { name: /access token/ }).count(), 1, "the form is named by its message");
    await snap(p, "10-token-form");
    // while it waits for a token the page does not knock again
    const attempts = sockets.length;
    assert.ok(attempts >= 1, "the page tried the WebSocket");
    await sleep(1500);
    assert.equal(sockets.length, attempts, "no new attempts while the form waits");

    await input.fill("not-the-token");
    await connect.click();
    await waitFor(async () => (await form.isVisible()) && /the token was refused/.test(await form.textContent()), { what: "the refusal" });
    assert.match(await form.textContent(), /This server needs an access token/);
    assert.equal(await badge(p), "token needed");
    await snap(p, "10-token-refused");

    await input.fill(TOKEN);
    await input.press("Enter");
    await connectedTo(p, securedDemo);
    await drawnAdvance("a", 0.3, p);
    assert.equal(await form.isVisible(), false, "the form is gone once connected");
    assert.ok(!p.url().includes("K3y"), "the token entered stays out of the address");
    await snap(p, "10-token-accepted");
    const unexpected = formTab.consoleErrors.filter((m) => !refusalLogged.test(m));
    assert.deepEqual(unexpected, [], "only the expected refusals were logged");
  });

  test("the CSV download of the page given its token in the form works", async () => {
    const p = formTab.page;
    const link = p.locator('#pane-a a[data-download="csv"]');
    const href = new URL(await link.getAttribute("href"), secured.url);
    assert.equal(href.searchParams.get("token"), TOKEN, "the link carries the token entered");
    const [download] = await Promise.all([p.waitForEvent("download"), link.click()]);
    assert.equal(await download.failure(), null, "the browser's download succeeded");
    assert.equal(download.suggestedFilename(), `${securedDemo}-trajectory.csv`);
    const lines = readFileSync(await download.path(), "utf8").trim().split("\n");
    assert.ok(lines.length > 10 && lines[0].startsWith("t,"), `the downloaded CSV has a header and rows: ${lines[0]}`);
    const response = await p.request.get(href.href);
    assert.equal(response.status(), 200);
  });
});

describe("the page's runs belong to its owner token; the demo is watched and forked", () => {
  // runs pause this long after their owner's last connection closed: short, so that a run still
  // going past it was taken back
  const GRACE_S = 3;
  let owned, ownedApi, ownedDemo, viewer;
  const badge = (on) => on.locator("#connection").textContent();
  const shows = async (on, runId) => {
    await waitFor(async () => (await badge(on)) === "connected", { what: "connected badge" });
    await waitFor(async () => (await on.locator("#pane-a").getAttribute("data-run-id")) === runId, { what: `${runId} in the main pane` });
  };
  const statusOf = async (runId) => (await ownedApi.getRun(runId)).status;
  const keptToken = (on) => on.evaluate(() => localStorage.getItem("biped.ownerToken"));

  before(async () => {
    owned = await startServer({ args: ["--orphan-grace-s", String(GRACE_S)] });
    ownedApi = await ApiClient.connect(owned.port);
    ownedDemo = (await ownedApi.request("hello", { clientName: "browser-test" })).hello.demoRunId;
    assert.ok(ownedDemo, "the server has a demo run");
    viewer = await openBrowser();
  });

  after(async () => {
    await viewer?.close();
    ownedApi?.close();
    await owned?.stop();
  });

  test("the demo pane shows no steering controls but a Fork button; the fork opens in its place, steerable", async () => {
    const tab = await viewer.newTab();
    const p = tab.page;
    try {
      await p.goto(owned.url);
      await shows(p, ownedDemo);
      await drawnAdvance("a", 0.2, p);
      const pane = p.locator("#pane-a");
      await waitFor(async () => (await pane.getAttribute("data-read-only")) !== null, { what: "the demo shown read-only" });
      for (const action of ["pause", "resume", "step", "reset", "stop"]) {
        assert.equal(await pane.locator(`button[data-action="${action}"]`).isVisible(), false, `no ${action} button on the demo`);
      }
      assert.equal(await pane.locator(".steer").isVisible(), false, "no live parameter controls on the demo");
      assert.equal(await pane.locator('.steer-row[data-key="stance_force"] input[type="range"]').isVisible(), false);
      const fork = pane.locator('button[data-action="fork"]');
      assert.equal(await fork.isVisible(), true, "a Fork button");
      assert.match(await pane.locator(".run-origin .origin-text").textContent(), new RegExp(`${ownedDemo} is the server's demo run`));
      await waitFor(async () => /demo/.test(await p.locator(`#runs tr[data-run-id="${ownedDemo}"]`).textContent()), { what: "the demo marked in the list" });
      await snap(pane, "11-demo-read-only");

      // should a steering request still reach the server, its refusal is said plainly
      await p.evaluate(() => document.querySelector('#pane-a button[data-action="pause"]').click());
      await waitFor(async () => /pause refused \(forbidden\)/.test(await p.locator("#pane-a .pane-message").textContent()), { what: "the refusal shown" });
      const refusal = await p.locator("#pane-a .pane-message").textContent();
      assert.match(refusal, new RegExp(`${ownedDemo} is the server's demo run, which only its operator may steer\\. Fork it`), refusal);
      assert.equal(await statusOf(ownedDemo), "RUN_STATUS_RUNNING", "the demo goes on");

      const demoBefore = await ownedApi.getRun(ownedDemo);
      await fork.click();
      const forkId = await waitFor(async () => { const id = await pane.getAttribute("data-run-id"); return id !== ownedDemo && id; }, { what: "the fork in the pane" });
      const forked = await waitFor(async () => { const r = await ownedApi.getRun(forkId); return r.status === "RUN_STATUS_RUNNING" && r; }, { what: "the fork running" });
      assert.equal(forked.forkedFrom, ownedDemo, "the fork's forkedFrom is the demo");
      assert.ok(forked.forkedAtSimTime >= demoBefore.simTime, `forked at ${forked.forkedAtSimTime} s, after the demo's ${demoBefore.simTime} s`);
      assert.ok(!forked.demo, "the fork is not the demo");
      // (playwright learns of the page's history.replaceState a moment later, the page being busy with the fork's past)
      await waitFor(() => new URL(p.url()).searchParams.get("run") === forkId, { what: "the address to name the fork" });
      await waitFor(async () => (await pane.getAttribute("data-read-only")) === null, { what: "the fork shown steerable" });
      assert.equal(await pane.locator(".run-origin .origin-text").textContent(), `fork of ${ownedDemo} at ${forked.forkedAtSimTime.toFixed(1)} s`);
      assert.equal(await pane.locator(".run-origin").isVisible(), true, "where the fork came from, shown");
      assert.equal(await fork.isVisible(), false, "no Fork button on the fork");
      assert.equal(await pane.locator(".pane-message").textContent(), "", "the refusal is gone with the demo");
      await drawnAdvance("a", 0.2, p);
      await waitFor(async () => new RegExp(`fork of ${ownedDemo}`).test(await p.locator(`#runs tr[data-run-id="${forkId}"]`).textContent()), { what: "the fork marked in the list" });
      await snap(pane, "11-fork");

      // the fork is steered: buttons and the live parameters
      await pane.locator('button[data-action="pause"]').click();
      await waitFor(async () => (await statusOf(forkId)) === "RUN_STATUS_PAUSED", { what: "the fork paused" });
      const row = pane.locator('.steer-row[data-key="stance_force"]');
      await row.locator('input[type="range"]').fill("1500");
      await waitFor(async () => /✓/.test(await row.locator(".field-note").textContent()), { what: "the change acknowledged" });
      assert.equal(paramValue(await ownedApi.getRun(forkId), "stance_force"), 1500, "R changed on the fork");
      await pane.locator('button[data-action="resume"]').click();
      await waitFor(async () => (await statusOf(forkId)) === "RUN_STATUS_RUNNING", { what: "the fork resumed" });
      const demoAfter = await ownedApi.getRun(ownedDemo);
      assert.equal(demoAfter.status, "RUN_STATUS_RUNNING");
      assert.equal(paramValue(demoAfter, "stance_force"), 1400, "the demo keeps its R");
      await pane.locator('button[data-action="stop"]').click();
      await waitFor(async () => (await statusOf(forkId)) === "RUN_STATUS_STOPPED", { what: "the fork stopped" });
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      await p.close();
    }
  });

  test("a reload, or the tab closed and opened again, takes the page's run back: it goes on past the grace and the page steers it", async () => {
    let tab = await viewer.newTab();
    try {
      await tab.page.goto(owned.url);
      await shows(tab.page, ownedDemo);
      const form = (selector) => tab.page.locator(`#start-form ${selector}`);
      await form("select[name=scenario]").selectOption("steady");
      await form(".params summary").click();
      await form('.param-row[data-key="duration"] input').fill("0");
      await form('.param-row[data-key="controller"] select').selectOption("regulated");
      await form("select[name=pacing]").selectOption("PACING_REALTIME");
      await form("button[type=submit]").click();
      const started = await waitFor(async () => /started (r\d+)/.exec(await form(".form-status").textContent()), { what: "started" });
      const runId = started[1];
      await shows(tab.page, runId);
      await drawnAdvance("a", 0.2, tab.page);
      const token = await keptToken(tab.page);
      assert.ok(/^[A-Za-z0-9_-]{16,128}$/.test(token || ""), `an owner token kept for the origin: ${token}`);

      await tab.page.reload();
      await shows(tab.page, runId);
      await drawnAdvance("a", 0.2, tab.page);
      assert.equal(await keptToken(tab.page), token, "the same token after the reload");
      await sleep((GRACE_S + 1.5) * 1000);
      assert.equal(await statusOf(runId), "RUN_STATUS_RUNNING", "taken back by the reloaded page: going on past the grace");
      await tab.page.click('#pane-a button[data-action="pause"]');
      await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_PAUSED", { what: "paused from the reloaded page" });
      await waitFor(async () => (await tab.page.locator("#pane-a").getAttribute("data-status")) === "paused", { what: "paused shown" });
      await tab.page.click('#pane-a button[data-action="resume"]');
      await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_RUNNING", { what: "resumed" });
      assert.deepEqual(tab.consoleErrors, [], "no console errors");

      // the tab closed, and opened again on its address
      await tab.page.close();
      tab = await viewer.newTab();
      await tab.page.goto(`${owned.url}?run=${runId}`);
      await shows(tab.page, runId);
      await drawnAdvance("a", 0.2, tab.page);
      await sleep((GRACE_S + 1.5) * 1000);
      assert.equal(await statusOf(runId), "RUN_STATUS_RUNNING", "taken back by the reopened tab: going on past the grace");
      const row = tab.page.locator('#pane-a .steer-row[data-key="stance_force"]');
      await row.locator('input[type="range"]').fill("1500");
      await waitFor(async () => /✓/.test(await row.locator(".field-note").textContent()), { what: "the change acknowledged" });
      assert.equal(paramValue(await ownedApi.getRun(runId), "stance_force"), 1500);
      await snap(tab.page.locator("#pane-a"), "12-taken-back");
      assert.deepEqual(tab.consoleErrors, [], "no console errors");

      // with no page of its owner open, the run pauses once the grace is over
      await tab.page.close();
      const closedAt = Date.now();
      await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_PAUSED", { what: "the orphan paused", timeoutMs: (GRACE_S + 10) * 1000 });
      assert.ok(Date.now() - closedAt >= (GRACE_S - 0.5) * 1000, "paused only after the grace");
      // and the owner's next page finds it paused and resumes it
      tab = await viewer.newTab();
      await tab.page.goto(`${owned.url}?run=${runId}`);
      await shows(tab.page, runId);
      await waitFor(async () => (await tab.page.locator("#pane-a").getAttribute("data-status")) === "paused", { what: "paused shown" });
      await tab.page.click('#pane-a button[data-action="resume"]');
      await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_RUNNING", { what: "resumed by its owner" });
      await tab.page.click('#pane-a button[data-action="stop"]');
      await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_STOPPED", { what: "stopped" });
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      if (!tab.page.isClosed()) await tab.page.close();
    }
  });
});

describe("a past the server does not replay: a run too long for it, a run kept only as a recording", () => {
  let viewer;
  before(async () => { viewer = await openBrowser(); });
  after(async () => { await viewer?.close(); });

  test("a run longer than the server's max-csv-rows is shown from now on, saying why", async () => {
    const short = await startServer({ args: ["--max-csv-rows", "500"] });
    const shortApi = await ApiClient.connect(short.port);
    const tab = await viewer.newTab();
    try {
      const demo = (await shortApi.request("hello", { clientName: "browser-test" })).hello.demoRunId;
      await waitFor(async () => (await shortApi.getRun(demo)).simTime >= 0.6, { what: "the demo past 500 ticks" });
      const atLoad = await shortApi.getRun(demo);
      await tab.page.goto(short.url);
      const pane = tab.page.locator("#pane-a");
      await waitFor(async () => (await pane.getAttribute("data-run-id")) === demo && (await pane.getAttribute("data-history")) === "refused",
                    { what: "the replay refused" });
      assert.match(await pane.locator(".pane-message").textContent(), /does not replay this run's past.*max-csv-rows/);
      assert.equal(await pane.locator("[data-past-note]").isVisible(), false, "no loading note left");
      await drawnAdvance("a", 0.3, tab.page);
      const velocity = await plotState("a", "velocity", tab.page);
      assert.ok(velocity.points > 10 && velocity.first >= atLoad.simTime, `live from the page load on (${velocity.first} s ≥ ${atLoad.simTime} s)`);
      await snap(pane, "13-past-refused");
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      await tab.page.close();
      shortApi.close();
      await short.stop();
    }
  });

  test("a run kept only as a recording by an earlier server is drawn from its trajectory download", async () => {
    const dataDir = mkdtempSync(join(tmpdir(), "biped-browser-data-"));
    let recorder = await startServer({ args: ["--data-dir", dataDir] });
    let recorderApi = await ApiClient.connect(recorder.port);
    const tab = await viewer.newTab();
    try {
      const created = await recorderApi.request("createRun", { scenario: "steady", durationS: 3, pacing: "PACING_AS_FAST_AS_POSSIBLE" });
      const runId = created.runCreated.run.runId;
      await waitFor(async () => (await recorderApi.getRun(runId)).status === "RUN_STATUS_FINISHED", { what: "the 3 s run to finish" });
      recorderApi.close();
      await recorder.stop();
      recorder = await startServer({ args: ["--data-dir", dataDir] });
      recorderApi = await ApiClient.connect(recorder.port);
      const run = await recorderApi.getRun(runId);
      assert.equal(run.recorded, true);
      assert.equal((await recorderApi.request("subscribe", { runId, maxRateHz: 100, fromSimTime: 0 })).error?.code, "invalid_state",
                   "the server does not stream a recording");
      await tab.page.goto(`${recorder.url}?run=${runId}`);
      const pane = tab.page.locator("#pane-a");
      await waitFor(async () => (await pane.getAttribute("data-run-id")) === runId && (await pane.getAttribute("data-history")) === "recording",
                    { what: "the recording shown" });
      const velocity = await waitFor(async () => { const v = await plotState("a", "velocity", tab.page); return v.last >= 3 - 1e-9 && v; }, { what: "the recording plotted" });
      assert.equal(velocity.first, 0);
      assert.equal(velocity.points, 301, "a point every 10 ms from 0 to 3 s");
      assert.ok((await plotState("a", "grf", tab.page)).points > 50, "the stances in the GRF plot");
      assert.ok(Math.abs((await drawn("a", tab.page)).simTime - 3) < 1e-9, "the runner as the run ended");
      assert.match(await pane.locator(".pane-message").textContent(), /kept only as a recording/);
      assert.match(await pane.locator('[data-field="status"]').textContent(), /finished/);
      assert.equal(await pane.locator(`[data-step-table] tbody tr[data-index="${run.lastStep.index}"]`).count(), 1, "its last step in the table");
      await snap(pane, "14-recording");
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      await tab.page.close();
      recorderApi.close();
      await recorder.stop();
      rmSync(dataDir, { recursive: true, force: true });
    }
  });

  test("an articulated run kept only as a recording keeps its knees: scrubbed back, the knees are the live run's", async () => {
    const dataDir = mkdtempSync(join(tmpdir(), "biped-browser-data-"));
    let recorder = await startServer({ args: ["--data-dir", dataDir] });
    let recorderApi = await ApiClient.connect(recorder.port);
    const tab = await viewer.newTab();
    try {
      const created = await recorderApi.request("createRun", { scenario: "steady", durationS: 2, pacing: "PACING_AS_FAST_AS_POSSIBLE", params: [
        { key: "model", text: "articulated" }, { key: "length_kp", number: 20000 }, { key: "length_kd", number: 600 },
        { key: "touchdown_length", number: 0.78 }] });
      const runId = created.runCreated.run.runId;
      await waitFor(async () => (await recorderApi.getRun(runId)).status === "RUN_STATUS_FINISHED", { what: "the 2 s run to finish" });
      // the run's own frames, from its whole past as the server replays it
      const sub = await recorderApi.subscribe(runId, 100, { fromSimTime: 0 });
      const live = await waitFor(() => { const f = sub.frames(); return f.length >= 201 && f; }, { what: "the run's 201 frames" });
      recorderApi.close();
      await recorder.stop();
      recorder = await startServer({ args: ["--data-dir", dataDir] });
      recorderApi = await ApiClient.connect(recorder.port);
      await tab.page.goto(`${recorder.url}?run=${runId}`);
      const pane = tab.page.locator("#pane-a");
      await waitFor(async () => (await pane.getAttribute("data-run-id")) === runId && (await pane.getAttribute("data-history")) === "recording",
                    { what: "the recording shown" });
      await waitFor(async () => { const v = await plotState("a", "velocity", tab.page); return v.last >= 2 - 1e-9 && v; }, { what: "the recording plotted" });
      const scrubber = pane.locator("input[data-scrub]");
      await waitFor(async () => !(await scrubber.isDisabled()), { what: "the scrubber usable" });
      for (const t of [0.37, 1.23, 1.81]) {
        await scrubber.evaluate((el, v) => { el.value = String(v); el.dispatchEvent(new Event("input", { bubbles: true })); }, t);
        const at = await waitFor(async () => { const d = await drawn("a", tab.page); return d?.scrubbed && Math.abs(d.simTime - t) < 0.006 && d; },
                                 { what: `the runner drawn at ${t} s` });
        const want = live.find((f) => Math.abs(f.simTime - at.simTime) < 1e-9);
        assert.ok(want, `a live frame at ${at.simTime} s`);
        assert.equal(at.knees?.length, 2, `both knees at ${at.simTime} s`);
        assert.ok(at.kneesPx?.[0] && at.kneesPx?.[1], "both knees drawn");
        for (let leg = 0; leg < 2; ++leg) {
          // the CSV's nine significant digits
          assert.ok(Math.abs(at.knees[leg].x - want.knee[leg].x) < 1e-6 && Math.abs(at.knees[leg].z - want.knee[leg].z) < 1e-6,
                    `knee ${leg} at ${at.simTime} s: ${JSON.stringify(at.knees[leg])} against the live ${JSON.stringify(want.knee[leg])}`);
        }
      }
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      await tab.page.close();
      recorderApi.close();
      await recorder.stop();
      rmSync(dataDir, { recursive: true, force: true });
    }
  });
});

describe("the gait-analysis pane", () => {
  let aServer, aApi, viewer, tab;
  const ORBIT = { run: { scenario: "steady", params: [{ key: "controller", text: "regulated" }] }, kind: "ANALYSIS_KIND_ORBIT" };
  const continuation = (from, to, steps) => ({ ...ORBIT, kind: "ANALYSIS_KIND_CONTINUATION", param: "stance_force", from, to, steps });
  const status = () => tab.page.locator("#an-status").textContent();
  const figure = (name) => tab.page.locator(`#analysis figure[data-plot="${name}"]`);
  const data = async (name, key) => figure(name).getAttribute(`data-${key}`);
  // what the page holds settles with the result: its status says done (or cancelled, refused)
  const settled = (pattern, what) => waitFor(async () => { const s = await status(); return pattern.test(s) && s; }, { what, timeoutMs: 60000 });
  const shownId = () => tab.page.locator("#analysis").getAttribute("data-analysis-id");
  /** Starts the analysis the form holds and waits until a new one's status matches `pattern`. */
  async function run(pattern, what, start = () => tab.page.click("#an-start")) {
    const before = await shownId();
    await start();
    await waitFor(async () => (await shownId()) !== before, { what: `${what}: started` });
    const id = await shownId();
    return waitFor(async () => { const s = await status(); return s.startsWith(`${id} `) && pattern.test(s) && s; }, { what, timeoutMs: 60000 });
  }
  /** Fills the form: a continuation of the regulated steady gait, or its orbit. */
  async function fill({ kind = "orbit", from = "", to = "", steps = "", period = "" } = {}) {
    const p = tab.page;
    await p.selectOption("#an-scenario", "steady");
    await p.selectOption("#an-controller", "regulated");
    await p.selectOption("#an-kind", kind);
    if (kind === "continuation") {
      await p.selectOption("#an-param", "stance_force");
      await p.fill("#an-from", String(from));
      await p.fill("#an-to", String(to));
      await p.fill("#an-steps", String(steps));
    }
    await p.fill("#an-period", String(period));
  }

  before(async () => {
    aServer = await startServer();
    aApi = await ApiClient.connect(aServer.port);
    viewer = await openBrowser();
    tab = { page: viewer.page, consoleErrors: viewer.consoleErrors };
    await tab.page.goto(aServer.url);
    await waitFor(async () => (await tab.page.locator("#connection").textContent()) === "connected", { what: "connected badge" });
  });
  after(async () => {
    await viewer?.close();
    aApi?.close();
    await aServer?.stop();
  });

  test("an orbit of the regulated steady gait: the unit-circle plot holds the server's multipliers, stated stable; the return map approaches the fixed point", async () => {
    const toggle = tab.page.locator("#analysis-toggle");
    await waitFor(async () => !(await toggle.isDisabled()), { what: "the analysis button enabled by the hello" });
    await toggle.click();
    assert.equal(await toggle.getAttribute("aria-expanded"), "true");
    assert.ok(await tab.page.locator("#analysis").isVisible(), "the pane opens");
    await fill();
    // by keyboard: the Start button takes Enter
    await run(/done/, "the orbit analysis done", async () => {
      await tab.page.locator("#an-start").focus();
      await tab.page.keyboard.press("Enter");
    });
    assert.equal(await tab.page.locator("#an-progress").textContent(), "1 / 1 orbits");

    const direct = await aApi.analyze(ORBIT);
    assert.ok(direct.result, "the API's own analysis");
    const orbit = direct.result.orbits[0];
    assert.equal(orbit.converged, true);
    const sent = orbit.multipliers.map((m) => [m.re ?? 0, m.im ?? 0]).sort((a, b) => a[0] - b[0] || a[1] - b[1]);
    const shown = JSON.parse(await data("multipliers", "multipliers"));
    assert.equal(shown.length, sent.length, "one point per multiplier");
    assert.equal(shown.length, 25, "the apex state's 25 multipliers");
    shown.forEach(([re, im], k) => {
      assert.ok(Math.abs(re - sent[k][0]) < 1e-9 && Math.abs(im - sent[k][1]) < 1e-9, `multiplier ${k}: ${re} ${im} against ${sent[k]}`);
    });
    const summary = tab.page.locator("#an-summary");
    assert.match(await summary.locator('[data-field="stability"]').textContent(), /^stable: all 25 multipliers inside the unit circle/);
    assert.equal(await summary.locator('[data-field="maxAbs"]').textContent(), orbit.maxAbsMultiplier.toFixed(4));
    assert.equal(await summary.locator('[data-field="speed"]').textContent(), `${orbit.speed.toFixed(4)} m/s`);
    assert.match(await summary.locator('[data-field="converged"]').textContent(), /^yes: period 1, \d+ Newton iterations/);
    assert.ok(orbit.maxAbsMultiplier < 1 && orbit.stable, "the server says stable");

    // the return map: the warm-up's apexes step to step, and the fixed point's hip speed
    const speeds = orbit.warmupApexSpeeds;
    assert.equal(speeds.length, 20, "the default warm-up of 20 steps");
    assert.equal(Number(await data("return-map", "points")), speeds.length - 1, "one point per pair of successive apexes");
    const hipVx = direct.started.stateVariables.findIndex((v) => v.name === "hip_vx");
    assert.ok(Math.abs(Number(await data("return-map", "fixed-point")) - orbit.state[hipVx]) < 1e-12, "the fixed point on the diagonal");
    await snap(tab.page.locator("#analysis"), "15-analysis-orbit");
    assert.deepEqual(tab.consoleErrors, [], "no console errors");
  });

  test("a short continuation over R: one branch point per node, |m| = 1 crossed, the period doubling listed as the server locates it", async () => {
    await fill({ kind: "continuation", from: 1400, to: 1750, steps: 4 });
    await run(/done/, "the continuation done");
    assert.equal(await tab.page.locator("#an-progress").textContent(), "5 / 5 orbits");
    const direct = await aApi.analyze(continuation(1400, 1750, 4));
    assert.equal(direct.result.complete, true);
    const nodes = direct.result.orbits.map((o) => [o.value, o.speed, o.maxAbsMultiplier]);
    assert.equal(nodes.length, 5);
    for (const name of ["branch-speed", "branch-multiplier"]) {
      assert.ok(await figure(name).isVisible(), `${name} shown`);
      assert.equal(Number(await data(name, "points")), 5, `${name}: one point per node`);
    }
    const shown = JSON.parse(await data("branch-multiplier", "nodes"));
    shown.forEach((node, k) => node.forEach((v, i) => assert.ok(Math.abs(v - nodes[k][i]) < 1e-9, `node ${k} field ${i}: ${v} against ${nodes[k][i]}`)));
    assert.ok(shown[0][2] < 1 && shown[4][2] > 1, "stable at 1400 N, unstable at 1750 N");
    const flips = direct.result.bifurcations.filter((b) => b.kind === "period_doubling");
    assert.equal(flips.length, 1, "the server finds one period doubling");
    const listed = tab.page.locator('#an-bifurcations li[data-kind="period_doubling"]');
    assert.equal(await listed.count(), 1, "listed once");
    assert.ok(Math.abs(Number(await listed.getAttribute("data-value")) - flips[0].value) < 1e-9, "at the server's value");
    assert.match(await listed.textContent(), new RegExp(`period doubling at stance_force = ${flips[0].value.toFixed(2)} N`));
    assert.equal(Number(await data("branch-multiplier", "bifurcations")), direct.result.bifurcations.length, "marked on the plot");
    // the nodes are offered for the multiplier plot; the first has the warm-up on the return map
    assert.equal(await tab.page.locator("#an-node option").count(), 5);
    assert.equal(Number(await data("return-map", "points")), 19);
    await tab.page.selectOption("#an-node", "4");
    assert.match(await tab.page.locator('#an-summary [data-field="stability"]').textContent(), /^unstable/);
    assert.equal(Number(await data("return-map", "points")), 0, "a later node has no warm-up");
    await snap(tab.page.locator("#analysis"), "16-analysis-continuation");
    assert.deepEqual(tab.consoleErrors, [], "no console errors");
  });

  test("a refused analysis shows the server's error by the field it names: an empty range, a period out of range", async () => {
    const p = tab.page;
    await fill({ kind: "continuation", from: 1400, to: 1400, steps: 4 });
    await p.click("#an-start");
    const direct = await aApi.request("analyze", continuation(1400, 1400, 4));
    assert.equal(direct.error?.field, "analyze.from");
    await settled(/refused/, "the refusal shown");
    assert.equal(await status(), `refused (analyze.from): ${direct.error.message}`);
    assert.equal(await p.locator("#an-status").getAttribute("data-code"), direct.error.code);
    const from = p.locator('.an-field[data-field="from"]');
    assert.match(await from.getAttribute("class"), /refused/);
    assert.equal(await from.locator(".field-note").textContent(), direct.error.message);
    await snap(p.locator("#analysis-form"), "17-analysis-refused");

    await fill({ kind: "orbit", period: 17 });
    await p.click("#an-start");
    const period = await aApi.request("analyze", { ...ORBIT, period: 17 });
    assert.equal(period.error?.field, "analyze.period");
    await waitFor(async () => (await status()).includes("analyze.period"), { what: "the period's refusal shown" });
    assert.equal(await status(), `refused (analyze.period): ${period.error.message}`);
    assert.match(await p.locator('.an-field[data-field="period"]').getAttribute("class"), /refused/);
    assert.doesNotMatch(await from.getAttribute("class"), /refused/, "the earlier error is cleared");
    assert.equal(await p.locator('.an-field[data-field="period"] .field-note').textContent(), period.error.message);
    assert.deepEqual(tab.consoleErrors, [], "no console errors");
  });

  test("Cancel stops a long continuation on the server: the page says cancelled with the orbits found so far", async () => {
    const p = tab.page;
    await fill({ kind: "continuation", from: 1400, to: 1750, steps: 400 });
    const before = await shownId();
    await p.click("#an-start");
    await waitFor(async () => (await shownId()) !== before, { what: "the long continuation started" });
    await waitFor(async () => Number(await p.locator("#an-progress").getAttribute("data-done")) >= 2, { what: "two nodes found", timeoutMs: 60000 });
    const id = await shownId();
    assert.match(id, /^a\d+$/);
    assert.equal(await p.locator("#an-start").isDisabled(), true, "no second start while one runs");
    await p.click("#an-cancel");
    const said = await settled(/cancelled/, "the cancel shown");
    const [, done, total] = /cancelled after (\d+) \/ (\d+) orbits/.exec(said);
    assert.equal(Number(total), 401);
    assert.ok(Number(done) >= 2 && Number(done) < 401, `stopped early (${done} of ${total})`);
    assert.equal(Number(await data("branch-speed", "points")), Number(done), "the orbits found so far are drawn");
    // the server has forgotten it: it ended
    assert.equal((await aApi.request("cancelAnalysis", { analysisId: id })).error?.code, "unknown_analysis");
    assert.equal(await p.locator("#an-start").isDisabled(), false);
    assert.equal(await p.locator("#an-cancel").isDisabled(), true);
    await snap(p.locator("#analysis"), "18-analysis-cancelled");
    assert.deepEqual(tab.consoleErrors, [], "no console errors");
  });
});

describe("reviewing and steering runs: re-attach, every step, sliders, controls, the runs list", () => {
  let srv, srvApi, viewer, p, hello;
  const form = (selector) => p.locator(`#start-form ${selector}`);
  const statusOf = async (runId) => (await srvApi.getRun(runId)).status;
  /** Starts a steady run from the form (open-ended unless `duration`); returns its id. */
  async function startFromForm({ duration = "0", keep = false, pacing = "PACING_REALTIME", paused = false } = {}) {
    await form("select[name=scenario]").selectOption("steady");
    if (!(await form("details.params").evaluate((d) => d.open))) await form(".params summary").click();
    await form('.param-row[data-key="duration"] input').fill(duration);
    await form("select[name=pacing]").selectOption(pacing);
    await form("input[name=startPaused]").setChecked(paused);
    await form("input[name=keepPrevious]").setChecked(keep);
    const before = await form(".form-status").textContent();
    await form("button[type=submit]").click();
    const started = await waitFor(async () => { const t = await form(".form-status").textContent(); return t !== before && /started (r\d+)/.exec(t); }, { what: "started" });
    await joined("a", started[1], p);
    return started[1];
  }
  const rowOf = (runId) => p.locator(`#runs tr[data-run-id="${runId}"]`);

  before(async () => {
    srv = await startServer();
    srvApi = await ApiClient.connect(srv.port);
    hello = (await srvApi.request("hello", { clientName: "browser-test" })).hello;
    viewer = await openBrowser();
    p = viewer.page;
    p.on("dialog", (d) => d.accept());
    await p.goto(srv.url);
    await joined("a", hello.demoRunId, p);
  });

  after(async () => {
    await viewer?.close();
    srvApi?.close();
    await srv?.stop();
  });

  test("the start form puts the controller up front, set to the demo's, and the runs list shows each run's controller", async () => {
    const demo = await srvApi.getRun(hello.demoRunId);
    const select = form('.controller-row .param-row[data-key="controller"] select');
    assert.equal(await select.isVisible(), true, "the controller outside the collapsed parameters");
    await waitFor(async () => (await select.inputValue()) === paramValue(demo, "controller"), { what: "the demo's controller chosen" });
    const runId = await startFromForm();
    assert.equal(paramValue(await srvApi.getRun(runId), "controller"), paramValue(demo, "controller"), "the new run is driven as the demo is");
    await waitFor(async () => (await rowOf(runId).locator("[data-controller]").textContent()) === paramValue(demo, "controller"), { what: "the controller in the list" });
    await waitFor(async () => (await rowOf(hello.demoRunId).locator("[data-controller]").textContent()) === paramValue(demo, "controller"), { what: "the demo's controller in the list" });
    // the table fits its box: nothing to scroll sideways
    const box = await p.locator(".runs-box .table-scroll").evaluate((e) => ({ scroll: e.scrollWidth, client: e.clientWidth }));
    assert.ok(box.scroll <= box.client + 1, `the runs table fits (${box.scroll} ≤ ${box.client})`);
    // the scenario note says the length once; the robustness scenario says what is run of it
    await form("select[name=scenario]").selectOption("steady");
    const steadyNote = await p.locator("#start-form .hint").first().textContent();
    assert.equal((steadyNote.match(/30 s/g) || []).length, 1, steadyNote);
    await form("select[name=scenario]").selectOption("robustness");
    assert.match(await p.locator("#start-form .hint").first().textContent(), /study of five R values.*base configuration.*steady/);
    await form("select[name=scenario]").selectOption("steady");
  });

  test("the runs list shows each run's controller and changed parameters from listRuns alone: no getRun per row", async () => {
    const created = await srvApi.request("createRun", { scenario: "steady", durationS: 0, startPaused: true,
                                                        params: [{ key: "controller", text: "paper" }, { key: "stance_force", number: 1500 }] });
    const runId = created.runCreated.run.runId;
    // what the page sends from now on
    await p.evaluate(() => {
      window.__sent = [];
      const send = WebSocket.prototype.send;
      WebSocket.prototype.send = function (data) { if (typeof data === "string") window.__sent.push(JSON.parse(data)); return send.call(this, data); };
    });
    await waitFor(async () => (await rowOf(runId).locator("[data-controller]").textContent()) === "paper", { what: "the run's controller in the list" });
    const changed = rowOf(runId).locator("[data-changed-params]");
    assert.match(await changed.getAttribute("data-changed-params"), /\bstance_force\b/);
    assert.match(await changed.textContent(), /stance_force 1500 N/);
    // the list reply's own short form, as the server gives it
    const listed = (await srvApi.request("listRuns", {})).runs.runs.find((r) => r.runId === runId);
    assert.equal(listed.controller, "paper");
    assert.equal(listed.params, undefined, "listRuns carries no full parameter list");
    for (const pv of listed.changedParams) if (pv.key !== "controller") assert.match(await changed.getAttribute("data-changed-params"), new RegExp(`\\b${pv.key}\\b`));
    await sleep(4500);  // two refreshes of the list
    const sent = await p.evaluate(() => window.__sent);
    assert.ok(sent.filter((m) => m.listRuns).length >= 2, "the list was refreshed");
    assert.deepEqual(sent.filter((m) => m.getRun).map((m) => m.getRun.runId), [], "no getRun for the rows");
    await srvApi.request("controlRun", { runId, action: "CONTROL_ACTION_STOP" });
  });

  test("a reload re-attaches to the page's run: it carries on, with its whole history drawn", async () => {
    const runId = await startFromForm();
    await drawnAdvance("a", 1.5, p);
    const before = await srvApi.getRun(runId);
    await p.reload();
    await joined("a", runId, p);
    assert.equal(await statusOf(runId), "RUN_STATUS_RUNNING", "the run went on");
    const velocity = await waitFor(async () => { const v = await plotState("a", "velocity", p); return v.last >= before.simTime && v; }, { what: "the past plotted" });
    assert.equal(velocity.first, 0, "the velocity plot starts at the run's t = 0");
    assert.ok(velocity.points >= Math.floor(before.simTime * FRAME_RATE_HZ), `every frame of its past (${velocity.points} for ${before.simTime} s)`);
    const [, last] = await drawnAdvance("a", 0.5, p);
    assert.ok(last.simTime > before.simTime + 0.5, "and it goes on live");
    const steps = Number(await p.locator("#pane-a [data-step-table]").getAttribute("data-rows"));
    assert.ok(steps >= before.stepCount, `its steps before the reload in the table (${steps} ≥ ${before.stepCount})`);
  });

  test("a finished run opened in a new tab shows every step: the step table holds the run's step count", async () => {
    const created = await srvApi.request("createRun", { scenario: "steady", durationS: 20, pacing: "PACING_AS_FAST_AS_POSSIBLE" });
    const runId = created.runCreated.run.runId;
    const run = await waitFor(async () => { const r = await srvApi.getRun(runId); return r.status === "RUN_STATUS_FINISHED" && r; }, { what: "the 20 s run to finish" });
    assert.ok(run.stepCount > 40, `${run.stepCount} steps`);
    const tab = await viewer.newTab();
    try {
      await tab.page.goto(`${srv.url}?run=${runId}`);
      await joined("a", runId, tab.page);
      const table = tab.page.locator("#pane-a [data-step-table]");
      await waitFor(async () => Number(await table.getAttribute("data-rows")) === run.stepCount, { what: `${run.stepCount} steps in the table` });
      const indices = await table.locator("tbody tr").evaluateAll((rows) => rows.map((r) => Number(r.dataset.index)));
      assert.deepEqual(indices, [...Array(run.stepCount).keys()].reverse(), "every step, newest first");
      const velocity = await plotState("a", "velocity", tab.page);
      assert.ok(Math.abs(velocity.last - 20) < 1e-9, "plotted to its end");
      assert.deepEqual(tab.consoleErrors, [], "no console errors");
    } finally {
      await tab.page.close();
      await p.bringToFront();
    }
  });

  test("Pause/Resume is one button; actions that do not apply to the run's status are greyed out", async () => {
    const runId = await startFromForm();
    const pane = p.locator("#pane-a");
    const button = (action) => pane.locator(`.run-controls button[data-action="${action}"]`);
    const toggle = pane.locator("button.pause-toggle");
    await waitFor(async () => (await pane.getAttribute("data-status")) === "running", { what: "running shown" });
    assert.equal(await toggle.textContent(), "Pause");
    assert.equal(await button("step").isDisabled(), true, "no single step while running");
    assert.equal(await button("stop").isDisabled(), false);
    await toggle.click();
    await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_PAUSED", { what: "paused on the server" });
    await waitFor(async () => (await toggle.textContent()) === "Resume", { what: "the toggle says Resume" });
    assert.equal(await button("step").isDisabled(), false, "single step while paused");
    await toggle.click();
    await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_RUNNING", { what: "resumed on the server" });
    await waitFor(async () => (await toggle.textContent()) === "Pause", { what: "the toggle says Pause" });
    await button("stop").click();
    await waitFor(async () => (await pane.getAttribute("data-status")) === "stopped", { what: "stopped shown" });
    assert.equal(await toggle.isDisabled(), true, "no pause or resume once stopped");
    assert.equal(await button("step").isDisabled(), true);
    assert.equal(await button("stop").isDisabled(), true, "no stop once stopped");
    assert.equal(await button("reset").isDisabled(), false, "a reset starts it again");
    assert.equal(await pane.locator(".pane-message").textContent(), "", "no message left by the controls");
    await snap(pane.locator(".controls"), "19-controls-stopped");
  });

  test("Push forward and a drag on the drawing push the run: the server takes the force asked for", async () => {
    const runId = await startFromForm({ paused: true });
    const pane = p.locator("#pane-a");
    await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_PAUSED", { what: "paused" });
    await waitFor(async () => (await pane.getAttribute("data-status")) === "paused", { what: "paused shown" });
    const force = async () => {
      const run = await srvApi.getRun(runId);
      const of = (key) => run.params.find((q) => q.key === key)?.number ?? 0;
      return [of("push_force_x"), of("push_force_z")];
    };
    assert.equal(await pane.locator('.steer input[name="push_force_x-slider"]').count(), 0, "the push is not a slider");
    const note = pane.locator("[data-push-note]");
    await pane.locator('input[name="push-impulse"]').fill("20");
    await pane.locator('input[name="push-duration"]').fill("0.1");
    await pane.locator('button[data-action="push-forward"]').click();
    await waitFor(async () => /^pushed \(200, 0\) N from t = /.test(await note.textContent()), { what: "the push acknowledged" });
    assert.deepEqual(await force(), [200, 0], "a paused run holds the push's force until it ticks");
    await pane.locator('button[data-action="push-backward"]').click();
    await waitFor(async () => /^pushed \(-200, 0\) N/.test(await note.textContent()), { what: "the backward push acknowledged" });
    assert.deepEqual(await force(), [-200, 0]);
    // a drag 30 px right and 20 px up: 300 N forward and 200 N up
    const box = await pane.locator("canvas.figure").boundingBox();
    const x = box.x + box.width / 2, y = box.y + box.height / 2;
    await p.mouse.move(x, y);
    await p.mouse.down();
    await p.mouse.move(x + 15, y - 10);
    await p.mouse.move(x + 30, y - 20);
    await p.mouse.up();
    await waitFor(async () => /^pushed \(300, 200\) N/.test(await note.textContent()), { what: "the drag's push acknowledged" });
    assert.deepEqual(await force(), [300, 200]);
    // a refused push says why, naming the field
    await pane.locator('input[name="push-duration"]').fill("20");
    await pane.locator('button[data-action="push-forward"]').click();
    await waitFor(async () => /^push refused \(push\.durationS\)/.test(await note.textContent()), { what: "the refusal" });
    await snap(pane.locator(".steer"), "25-push");
    await srvApi.request("controlRun", { runId, action: "CONTROL_ACTION_STOP" });
  });

  test("sliders span their parameter's range and reach both ends: the server acknowledges the extreme values", async () => {
    const runId = await startFromForm({ paused: true });
    for (const key of ["leg_extension", "stance_force"]) {
      const param = hello.params.find((x) => x.key === key);
      const row = p.locator(`#pane-a .steer-row[data-key="${key}"]`);
      const slider = row.locator('input[type="range"]');
      assert.equal(Number(await slider.getAttribute("max")), param.max, `${key}: the slider ends at the range's ${param.max}`);
      const low = Number(await slider.getAttribute("min"));
      // R's real lower bound is the body's weight (hello's model), which it must exceed
      const floor = key === "stance_force" ? hello.model.weightN : (param.min ?? 0);
      if (param.minExclusive) assert.ok(low > floor && low - floor <= Number(await slider.getAttribute("step")) + 1e-12, `${key}: a step above the excluded ${floor}`);
      else assert.equal(low, param.min ?? 0, `${key}: the slider starts at the range's ${param.min}`);
      await slider.focus();
      await slider.press("End");
      await waitFor(async () => paramValue(await srvApi.getRun(runId), key) === param.max, { what: `${key} = ${param.max} on the server` });
      await waitFor(async () => /✓/.test(await row.locator(".field-note").textContent()), { what: "acknowledged" });
      if (key === "stance_force") {
        await slider.press("Home");
        await waitFor(async () => paramValue(await srvApi.getRun(runId), key) === low, { what: `${key} = ${low} (just above m g) on the server` });
      }
      if (key === "leg_extension") {
        await slider.press("Home");
        await waitFor(async () => paramValue(await srvApi.getRun(runId), key) === param.min, { what: `${key} = ${param.min} on the server` });
        await waitFor(async () => new RegExp(`✓ ${param.min} m`).test(await row.locator(".field-note").textContent()), { what: "the low end acknowledged" });
      }
    }
    await srvApi.request("controlRun", { runId, action: "CONTROL_ACTION_STOP" });
  });

  test("one change per gesture: five arrow presses on the R slider make one setParams and one plot mark", async () => {
    const runId = await startFromForm({ paused: true });
    const stream = await srvApi.subscribe(runId, 10);
    const row = p.locator('#pane-a .steer-row[data-key="stance_force"]');
    const slider = row.locator('input[type="range"]');
    const step = Number(await slider.getAttribute("step"));
    assert.equal(step, 10, "R moves by 10 N a press");
    const start = paramValue(await srvApi.getRun(runId), "stance_force");
    await slider.focus();
    for (let i = 0; i < 5; i++) await slider.press("ArrowRight");
    await waitFor(async () => /✓/.test(await row.locator(".field-note").textContent()), { what: "the burst acknowledged" });
    assert.equal(paramValue(await srvApi.getRun(runId), "stance_force"), start + 5 * step);
    // a second, typed change: once its event is in, every event of the burst is too
    const field = row.locator('input[type="number"]');
    await field.fill("1500");
    await field.press("Enter");
    const changes = () => stream.events().filter((e) => e.type === "EVENT_TYPE_PARAM_CHANGE" && e.key === "stance_force");
    await waitFor(() => changes().some((e) => e.value === 1500), { what: "the typed change's event" });
    assert.deepEqual(changes().map((e) => e.value), [start + 5 * step, 1500], "one change for the five presses, one for the typed value");
    const marks = await waitFor(async () => { const m = await plotHook("a", "velocity", "mark-times", p); return m.length === 2 && m; }, { what: "two plot marks" });
    assert.equal(marks.length, 2);
    await srvApi.request("controlRun", { runId, action: "CONTROL_ACTION_STOP" });
  });

  test("a new run from the form stops the run it replaces, unless the previous run is kept", async () => {
    const first = await startFromForm();
    const second = await startFromForm();
    await waitFor(async () => (await statusOf(first)) === "RUN_STATUS_STOPPED", { what: `${first} stopped when ${second} replaced it` });
    assert.equal(await statusOf(second), "RUN_STATUS_RUNNING");
    const third = await startFromForm({ keep: true });
    assert.equal(await statusOf(third), "RUN_STATUS_RUNNING");
    assert.equal(await statusOf(second), "RUN_STATUS_RUNNING", `${second} kept going, as asked`);
    await srvApi.request("controlRun", { runId: second, action: "CONTROL_ACTION_STOP" });
  });

  test("stop and delete from the runs list act on the server; listRuns agrees", async () => {
    const runId = await startFromForm({ keep: true });
    await waitFor(async () => (await rowOf(runId).count()) === 1, { what: "the run in the list" });
    assert.equal(await rowOf(hello.demoRunId).locator("button[data-run-action]").count(), 0, "no stop or delete on the demo");
    await rowOf(runId).locator('button[data-run-action="stop"]').click();
    await waitFor(async () => (await statusOf(runId)) === "RUN_STATUS_STOPPED", { what: "stopped" });
    await waitFor(async () => (await rowOf(runId).getAttribute("data-status")) === "stopped", { what: "stopped in the list" });
    assert.equal(await rowOf(runId).locator('button[data-run-action="stop"]').isDisabled(), true, "no stop once stopped");
    await rowOf(runId).locator('button[data-run-action="delete"]').click();
    await waitFor(async () => !((await srvApi.request("listRuns", {})).runs.runs || []).some((r) => r.runId === runId), { what: "gone from listRuns" });
    await waitFor(async () => (await rowOf(runId).count()) === 0, { what: "gone from the list" });
    await waitFor(async () => /deleted/.test(await p.locator("#pane-a .pane-message").textContent()), { what: "the pane says so" });
    assert.deepEqual(viewer.consoleErrors, [], "no console errors");
  });
});

test("a refused download says why: the server's answer to a CSV over its max-csv-rows", async () => {
  const short = await startServer({ args: ["--max-csv-rows", "500"] });
  const shortApi = await ApiClient.connect(short.port);
  const viewer = await openBrowser();
  try {
    const demo = (await shortApi.request("hello", { clientName: "browser-test" })).hello.demoRunId;
    await waitFor(async () => (await shortApi.getRun(demo)).simTime >= 0.6, { what: "the demo past 500 ticks" });
    const refused = await fetch(`${short.url}runs/${demo}/trajectory.csv`);
    assert.equal(refused.status, 413);
    const why = (await refused.text()).trim();
    await viewer.page.goto(short.url);
    const pane = viewer.page.locator("#pane-a");
    await waitFor(async () => (await pane.getAttribute("data-run-id")) === demo, { what: "the demo shown" });
    await pane.locator('a[data-download="csv"]').click();
    await waitFor(async () => /refused the download/.test(await pane.locator(".pane-message").textContent()), { what: "the refusal said" });
    const message = await pane.locator(".pane-message").textContent();
    assert.match(message, /HTTP 413/);
    // the server's own words (the run has gone on meanwhile: its tick count has grown)
    const words = new RegExp(why.replace(/[.*+?^${}()|[\]\\]/g, "\\$&").replace(/\d+ ticks/, "\\d+ ticks"));
    assert.match(message, words, `the server's answer, ${why}, in ${message}`);
    assert.match(message, /more than max-csv-rows 500/);
    await snap(pane, "20-download-refused");
  } finally {
    await viewer.close();
    shortApi.close();
    await short.stop();
  }
});

describe("reviewing runs: zoom, scrub, overlay, export, the stride speed", () => {
  let finishedId, otherId;
  /** A finished as-fast-as-possible run of `durationS` with `params`, its id. */
  async function finishedRun(durationS, params = []) {
    const created = await api.request("createRun", { scenario: "steady", durationS, pacing: "PACING_AS_FAST_AS_POSSIBLE", params });
    const runId = created.runCreated.run.runId;
    await waitFor(async () => (await api.getRun(runId)).status === "RUN_STATUS_FINISHED", { what: `${runId} to finish`, timeoutMs: 30000 });
    return runId;
  }
  /** A tab of its own showing `query` (?run=…), with `runs` joined in their panes. */
  async function tabShowing(query, runs) {
    const tab = await browser.newTab();
    await tab.page.goto(`${server.url}${query}`);
    for (const [pane, runId] of runs) await joined(pane, runId, tab.page);
    return tab;
  }
  const xRange = (on, name = "velocity", pane = "a") => plotHook(pane, name, "x-range", on);

  before(async () => {
    finishedId = await finishedRun(3);
    otherId = await finishedRun(3, [{ key: "stance_force", number: 1750 }]);
  });
  after(async () => { await page.bringToFront(); });

  test("dragging over a plot zooms its time axis; a double-click restores it; the full-run window spans the run", async () => {
    const tab = await tabShowing(`?run=${finishedId}`, [["a", finishedId]]);
    try {
      const p = tab.page;
      const initial = await waitFor(async () => { const r = await xRange(p); return r[0] === 0 && r[1] >= 3 && r; }, { what: "the scrolling window" });
      const over = p.locator('#pane-a figure[data-plot="velocity"] .u-over');
      const box = await over.boundingBox();
      await p.mouse.move(box.x + box.width * 0.2, box.y + box.height / 2);
      await p.mouse.down();
      await p.mouse.move(box.x + box.width * 0.35, box.y + box.height / 2, { steps: 4 });
      await p.mouse.move(box.x + box.width * 0.5, box.y + box.height / 2, { steps: 4 });
      await p.mouse.up();
      const zoomed = await waitFor(async () => { const r = await xRange(p); return r[1] - r[0] < (initial[1] - initial[0]) * 0.5 && r; }, { what: "the zoomed range" });
      const expected = [initial[0] + 0.2 * (initial[1] - initial[0]), initial[0] + 0.5 * (initial[1] - initial[0])];
      assert.ok(Math.abs(zoomed[0] - expected[0]) < 0.1 && Math.abs(zoomed[1] - expected[1]) < 0.1, `zoomed to the dragged span (${zoomed} for ${expected})`);
      // the time plots zoom together: the stride-speed plot shows the same span
      assert.deepEqual(await waitFor(async () => { const r = await xRange(p, "speed"); return r[0] === zoomed[0] && r; }, { what: "the speed plot zoomed too" }), zoomed);
      assert.equal(await p.locator('#pane-a figure[data-plot="velocity"]').getAttribute("data-zoomed"), "true");
      await snap(p.locator("#pane-a .plots"), "21-zoomed");
      await over.dblclick();
      await waitFor(async () => { const r = await xRange(p); return r[0] === initial[0] && r[1] === initial[1]; }, { what: "the range restored" });
      await p.click('#pane-a [data-plot-view="full"]');
      await waitFor(async () => { const r = await xRange(p); return r[0] === 0 && Math.abs(r[1] - 3) < 1e-9; }, { what: "the full run, 0–3 s" });
      // the wheel zooms in about the pointer
      await over.hover();
      await p.mouse.wheel(0, -200);
      await waitFor(async () => { const r = await xRange(p); return r[1] - r[0] < 3 - 0.1; }, { what: "the wheel to zoom in" });
      assert.deepEqual(tab.consoleErrors, []);
    } finally { await tab.page.close(); }
  });

  test("the full-run overview marks the window the plots show; a click or a drag on it moves the window, the end follows the run", async () => {
    const runId = await finishedRun(20);
    const tab = await tabShowing(`?run=${runId}`, [["a", runId]]);
    try {
      const p = tab.page;
      const strip = p.locator('#pane-a figure[data-plot="overview"]');
      const hook = () => strip.evaluate((box) => box.overviewHook());
      const near = (a, b, tol = 0.25) => Math.abs(a - b) <= tol;
      // the whole run under the scrolling window: the velocity plot's last 6 s marked
      const start = await waitFor(async () => { const o = await hook(); return o.span && near(o.span[1], 20, 0.02) && o.window && near(o.window[1], 20) && o; },
                                  { what: "the overview over 0–20 s with the last seconds marked" });
      assert.ok(start.span[0] <= 0.01, `it starts at the run's start (${start.span})`);
      const v0 = await xRange(p);
      assert.ok(near(start.window[0], v0[0]) && near(start.window[1], v0[1]), `the window marked is the plot's (${start.window} for ${v0})`);
      let box = await strip.locator("canvas").boundingBox();
      const at = (t) => box.x + box.width * t / 20;
      // a click centres the window there; the scroll is paused
      await p.mouse.click(at(5), box.y + box.height / 2);
      const moved = await waitFor(async () => { const r = await xRange(p); return near((r[0] + r[1]) / 2, 5, 0.3) && r; }, { what: "the window centred on 5 s" });
      assert.ok(near(moved[1] - moved[0], v0[1] - v0[0], 0.05), "the window keeps its span");
      assert.equal(await p.locator('#pane-a [data-plot-action="freeze"]').getAttribute("aria-pressed"), "true", "the scroll paused there");
      const o1 = await waitFor(async () => { const o = await hook(); return near(o.window[0], moved[0]) && o; }, { what: "the overview's window moved" });
      assert.ok(near(o1.window[1], moved[1]));
      await snap(p.locator("#pane-a .plots"), "22-overview");
      box = await strip.locator("canvas").boundingBox();  // the screenshot may have scrolled it
      // a drag carries it along; to the end, it follows the run again
      await p.mouse.move(at(5), box.y + box.height / 2);
      await p.mouse.down();
      await p.mouse.move(at(10), box.y + box.height / 2, { steps: 5 });
      await waitFor(async () => { const r = await xRange(p); return near((r[0] + r[1]) / 2, 10, 0.3); }, { what: "the window dragged to 10 s" });
      await p.mouse.move(box.x + box.width - 1, box.y + box.height / 2, { steps: 5 });
      await p.mouse.up();
      await waitFor(async () => { const r = await xRange(p); return near(r[1], 20, 0.05); }, { what: "the window back at the run's end" });
      assert.equal(await p.locator('#pane-a [data-plot-action="freeze"]').getAttribute("aria-pressed"), "false", "following the run again");
      // zoomed, the window keeps the zoom's span where it is moved; the arrow keys step it by a second
      const over = p.locator('#pane-a figure[data-plot="velocity"] .u-over');
      const ob = await over.boundingBox();
      box = await strip.locator("canvas").boundingBox();
      await p.mouse.move(ob.x + ob.width * 0.4, ob.y + ob.height / 2);
      await p.mouse.down();
      await p.mouse.move(ob.x + ob.width * 0.6, ob.y + ob.height / 2, { steps: 4 });
      await p.mouse.up();
      const zoomed = await waitFor(async () => { const r = await xRange(p); return r[1] - r[0] < 2 && r; }, { what: "zoomed" });
      await p.mouse.click(at(8), box.y + box.height / 2);
      const z = await waitFor(async () => { const r = await xRange(p); return near((r[0] + r[1]) / 2, 8, 0.3) && r; }, { what: "the zoomed window at 8 s" });
      assert.ok(near(z[1] - z[0], zoomed[1] - zoomed[0], 1e-6), "the zoom's span kept");
      await p.keyboard.press("ArrowLeft");
      await waitFor(async () => { const r = await xRange(p); return near((r[0] + r[1]) / 2, 7, 0.3); }, { what: "ArrowLeft to step it back a second" });
      assert.deepEqual(tab.consoleErrors, []);
    } finally { await tab.page.close(); }
  });

  test("Pause scroll keeps the time plots' window while the demo goes on; Follow the run scrolls again", async () => {
    const tab = await tabShowing(`?run=${demoRunId}`, [["a", demoRunId]]);
    try {
      const p = tab.page;
      await drawnAdvance("a", 0.2, p);
      await p.click('#pane-a [data-plot-action="freeze"]');
      const frozen = await xRange(p);
      await drawnAdvance("a", 1, p);
      assert.deepEqual(await xRange(p), frozen, "the window stayed while the run went on");
      assert.ok(!(await p.locator("#pane-a input[data-scrub]").isDisabled()), "a paused scroll may be scrubbed");
      await p.click('#pane-a [data-plot-action="freeze"]');
      await waitFor(async () => (await xRange(p))[1] > frozen[1] + 0.5, { what: "the window to follow the run again" });
      assert.deepEqual(tab.consoleErrors, []);
    } finally { await tab.page.close(); }
  });

  test("the scrubber over a finished run redraws the runner at the chosen time, with the time cursor on the plots", async () => {
    const tab = await tabShowing(`?run=${finishedId}`, [["a", finishedId]]);
    try {
      const p = tab.page;
      const scrubber = p.locator("#pane-a input[data-scrub]");
      await waitFor(async () => !(await scrubber.isDisabled()) && Number(await scrubber.getAttribute("max")) >= 3 - 1e-9, { what: "the scrubber over 0–3 s" });
      const end = await waitFor(() => drawn("a", p), { what: "drawn" });
      assert.ok(Math.abs(end.simTime - 3) < 1e-9, "drawn at the end first");
      await scrubber.evaluate((el) => { el.value = "1.23"; el.dispatchEvent(new Event("input", { bubbles: true })); });
      const at = await waitFor(async () => { const d = await drawn("a", p); return d?.scrubbed && Math.abs(d.simTime - 1.23) < 0.006 && d; }, { what: "the runner drawn at 1.23 s" });
      assert.ok(Math.abs(await plotHook("a", "velocity", "cursor", p) - at.simTime) < 1e-9, "the plots' time cursor at the drawn time");
      assert.notDeepEqual(at.cm, end.cm, "a different state of the runner");
      await snap(p.locator("#pane-a"), "22-scrubbed");
      // the pointer over a time plot moves the drawing too
      const over = p.locator('#pane-a figure[data-plot="velocity"] .u-over');
      const box = await over.boundingBox();
      const range = await xRange(p);
      await p.mouse.move(box.x + box.width * 0.25, box.y + box.height / 2);
      const pointed = range[0] + 0.25 * (range[1] - range[0]);
      await waitFor(async () => { const d = await drawn("a", p); return Math.abs(d.simTime - pointed) < 0.05; }, { what: `the runner drawn near ${pointed} s` });
      assert.deepEqual(tab.consoleErrors, []);
    } finally { await tab.page.close(); }
  });

  test("overlay draws the compared run on the first pane's plots, on the same axes", async () => {
    const tab = await tabShowing(`?run=${finishedId}&compare=${otherId}`, [["a", finishedId], ["b", otherId]]);
    try {
      const p = tab.page;
      const button = p.locator('#pane-a [data-plot-action="overlay"]');
      await waitFor(() => button.isVisible(), { what: "the overlay button with two panes" });
      assert.equal(await plotHook("a", "velocity", "overlay", p), null);
      await button.click();
      const own = (await plotState("a", "velocity", p)).points, theirs = (await plotState("b", "velocity", p)).points;
      const overlay = await waitFor(() => plotHook("a", "velocity", "overlay", p), { what: "the overlay drawn" });
      assert.equal(overlay.series, 2, "the compared run's vx and vz");
      // both runs on the same 10 ms grid from t = 0: the joined time column is that grid
      assert.equal(overlay.points, Math.max(own, theirs));
      assert.equal((await waitFor(() => plotHook("a", "speed", "overlay", p), { what: "the speed overlay" })).series, 1);
      assert.equal((await plotHook("a", "eri", "overlay", p)).series, 1);
      await snap(p.locator("#pane-a .plots"), "23-overlay");
      await button.click();
      await waitFor(async () => (await plotHook("a", "velocity", "overlay", p)) === null, { what: "the overlay gone" });
      assert.deepEqual(tab.consoleErrors, []);
    } finally { await tab.page.close(); }
  });

  test("each plot's PNG button downloads a PNG of it", async () => {
    const tab = await tabShowing(`?run=${finishedId}`, [["a", finishedId]]);
    try {
      const p = tab.page;
      const [download] = await Promise.all([p.waitForEvent("download"), p.click('#pane-a figure[data-plot="speed"] button[data-export]')]);
      assert.equal(download.suggestedFilename(), `${finishedId}-speed.png`);
      const bytes = readFileSync(await download.path());
      assert.deepEqual([...bytes.subarray(0, 8)], [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a], "the PNG signature");
      assert.ok(bytes.length > 1000, `a picture (${bytes.length} bytes)`);
    } finally { await tab.page.close(); }
  });

  test("an as-fast-as-possible run's stride speeds are the CSV's: the CM's travel between touchdowns over their times", async () => {
    const created = await api.request("createRun", { scenario: "steady", durationS: 20, pacing: "PACING_AS_FAST_AS_POSSIBLE", startPaused: true,
                                                      params: [{ key: "controller", text: "regulated" }] });
    const runId = created.runCreated.run.runId;
    const tab = await tabShowing(`?run=${runId}`, [["a", runId]]);
    try {
      const p = tab.page;
      await api.request("controlRun", { runId, action: "CONTROL_ACTION_RESUME" });
      await waitFor(async () => (await api.getRun(runId)).status === "RUN_STATUS_FINISHED", { what: "the run to finish", timeoutMs: 30000 });
      // the touchdown times, from the server's replay, and the CM's x at each from the 1 ms CSV
      const past = await api.subscribe(runId, FRAME_RATE_HZ, { fromSimTime: 0 });
      await waitFor(() => past.events().some((e) => e.type === "EVENT_TYPE_HISTORY_END"), { what: "the replay" });
      const tds = past.events().filter((e) => e.type === "EVENT_TYPE_TOUCHDOWN").map((e) => e.step.tTouchdown ?? 0);
      const [header, ...rows] = (await (await fetch(`${server.url}runs/${runId}/trajectory.csv`)).text()).trim().split("\n");
      const col = header.split(",");
      const [it, ix] = [col.indexOf("t"), col.indexOf("x")];
      const ts = rows.map((r) => Number(r.split(",")[it])), xs = rows.map((r) => Number(r.split(",")[ix]));
      const xAt = (t) => { let i = ts.findIndex((u) => u >= t); if (ts[i] === t || i <= 0) return xs[Math.max(i, 0)]; return xs[i - 1] + (xs[i] - xs[i - 1]) * (t - ts[i - 1]) / (ts[i] - ts[i - 1]); };
      const expected = tds.slice(1).map((t, k) => [t, (xAt(t) - xAt(tds[k])) / (t - tds[k])]);
      assert.ok(expected.length > 30, `${expected.length} strides`);
      let worst = null;
      await waitFor(async () => {
        const shown = await plotHook("a", "speed", "latest", p);
        const want = expected.slice(-shown.length);
        if (shown.length !== Math.min(expected.length, 200)) { worst = `${shown.length} points for ${expected.length} strides`; return false; }
        const errors = shown.map(([t, v], k) => (Math.abs(t - want[k][0]) > 1e-9 || v == null ? Infinity : Math.abs(v - want[k][1])));
        worst = Math.max(...errors);
        return worst < 0.01;
      }, { what: "the stride speeds of the CSV", timeoutMs: 30000 }).catch((error) => { throw new Error(`${error.message} (worst: ${worst})`); });
      const speeds = expected.map(([, v]) => v);
      // the regulated gait holds its speed: no stride far from it (the spikes of frames carried forward)
      assert.ok(Math.min(...speeds) > 2.5 && Math.max(...speeds) < 4.5, `speeds ${Math.min(...speeds)}–${Math.max(...speeds)} m/s`);
      await snap(p.locator("#pane-a .plots"), "24-afap-stride-speed");
    } finally { await tab.page.close(); }
  });
});
