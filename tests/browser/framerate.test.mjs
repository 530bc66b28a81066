// The viewer's frame rate with two panes against one, in a real (headless, software-rendered)
// Chromium against a real biped-server. Absolute figures depend on the machine and on what else
// runs on it, so the two configurations are measured in the same run, alternating, and only
// their ratio is checked (loosely); the figures are printed.
//
// A measurement: the page open on one run (?run=…) or on two side by side (?run=…&compare=…),
// both live real-time runs, their past drawn; then requestAnimationFrame callbacks counted over
// MEASURE_MS of wall time.
import { test, before, after } from "node:test";
import assert from "node:assert/strict";
import { checkPrerequisites, startServer, ApiClient, openBrowser, waitFor, sleep } from "./support.mjs";

const ROUNDS = Number(process.env.BIPED_FPS_ROUNDS || 5);
const MEASURE_MS = Number(process.env.BIPED_FPS_MEASURE_MS || 3000);
const SETTLE_MS = 1500;     // after the panes joined: the first full redraws are not the steady state
const MIN_RATIO = 0.7;      // two-pane fps at least this share of one-pane fps

let server, api, browser;

before(async () => {
  checkPrerequisites();
  server = await startServer();
  api = await ApiClient.connect(server.port);
  await api.request("hello", { clientName: "framerate-test" });
  browser = await openBrowser();
});

after(async () => {
  await browser?.close();
  api?.close();
  await server?.stop();
});

const median = (xs) => { const s = [...xs].sort((a, b) => a - b), m = s.length >> 1; return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2; };

/** Frames per second the page draws over `ms`: requestAnimationFrame callbacks over wall time. */
const framesPerSecond = (page, ms) => page.evaluate((ms) => new Promise((resolve) => {
  let frames = 0;
  const t0 = performance.now();
  const tick = (t) => {
    frames++;
    if (t - t0 < ms) requestAnimationFrame(tick);
    else resolve((frames - 1) * 1000 / (t - t0));
  };
  requestAnimationFrame(tick);
}), ms);

async function open(page, url, panes) {
  await page.goto(url);
  for (const [pane, runId] of panes) {
    const el = page.locator(`#pane-${pane}`);
    await waitFor(async () => (await el.getAttribute("data-run-id")) === runId && (await el.getAttribute("data-history")) === "joined",
                  { what: `pane ${pane} to show ${runId} with its past`, timeoutMs: 30000 });
  }
  await sleep(SETTLE_MS);
}

test("two panes draw at no less than 0.7 of one pane's frame rate (medians of alternating measurements)", { timeout: 300000 }, async () => {
  const runs = [];
  for (const force of [1400, 1750]) {
    const reply = await api.request("createRun", { scenario: "steady", durationS: 0, pacing: "PACING_REALTIME",
                                                   params: [{ key: "controller", text: "regulated" }, { key: "stance_force", number: force }] });
    assert.ok(reply.runCreated, JSON.stringify(reply.error));
    runs.push(reply.runCreated.run.runId);
  }
  // the plots full: past the 6 s velocity window, some strides on the others
  await waitFor(async () => (await api.getRun(runs[1])).simTime >= 8, { what: "8 s of both runs", timeoutMs: 30000 });
  const page = browser.page;
  const one = [], two = [];
  for (let round = 0; round < ROUNDS; round++) {
    // alternate which configuration goes first, so a drift in the machine's load favours neither
    const order = round % 2 ? ["two", "one"] : ["one", "two"];
    for (const which of order) {
      if (which === "one") {
        await open(page, `${server.url}?run=${runs[0]}`, [["a", runs[0]]]);
        one.push(await framesPerSecond(page, MEASURE_MS));
      } else {
        await open(page, `${server.url}?run=${runs[0]}&compare=${runs[1]}`, [["a", runs[0]], ["b", runs[1]]]);
        two.push(await framesPerSecond(page, MEASURE_MS));
      }
    }
  }
  // the ratio of each round's two measurements, taken back to back, then their median: a change
  // of the machine's load between rounds cancels out
  const m1 = median(one), m2 = median(two), ratio = median(one.map((x, i) => two[i] / x));
  const show = (xs) => xs.map((x) => x.toFixed(1)).join(", ");
  console.log(`frame rate, ${ROUNDS} rounds of ${MEASURE_MS} ms each, alternating:`);
  console.log(`  one pane:  median ${m1.toFixed(1)} fps  [${show(one)}]`);
  console.log(`  two panes: median ${m2.toFixed(1)} fps  [${show(two)}]`);
  console.log(`  two / one: ${ratio.toFixed(3)} (median of the rounds' ratios; at least ${MIN_RATIO} required)`);
  assert.deepEqual(browser.consoleErrors, [], "no console errors while drawing");
  assert.ok(ratio >= MIN_RATIO, `two panes at ${m2.toFixed(1)} fps, one pane at ${m1.toFixed(1)} fps: ratio ${ratio.toFixed(3)} < ${MIN_RATIO}`);
});
