// Shared fixtures of the browser tests: a real biped-server process on a loopback port, a
// WebSocket API client (to check what the page did, through the API), Debian's Chromium through
// playwright-core, and screenshots kept as test artefacts.
import { mkdtempSync, mkdirSync, existsSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join, resolve, dirname } from "node:path";
import { fileURLToPath } from "node:url";
import { serverPath, sleep, startServer as startBipedServer, waitFor as pollUntil, webRoot } from "../support/server.mjs";
const { default: WebSocket } = await import("ws").catch(() => ({ default: null }));
const { chromium } = await import("playwright-core").catch(() => ({ chromium: null }));

const here = dirname(fileURLToPath(import.meta.url));
export { serverPath, webRoot, sleep };
export const chromiumPath = process.env.BIPED_CHROMIUM || "/usr/bin/chromium";
export const artifactDir = process.env.BIPED_BROWSER_ARTIFACTS || resolve(here, "artifacts");
mkdirSync(artifactDir, { recursive: true });

/** Polls `probe` until it returns a truthy value (../support/server.mjs), by default for 15 s. */
export const waitFor = (probe, options = {}) => pollUntil(probe, { timeoutMs: 15000, intervalMs: 100, ...options });

/** What must be installed before the suite can run, with the command that installs it. */
export function checkPrerequisites() {
  const needed = [
    [resolve(here, "node_modules/playwright-core"), "run `npm ci` in tests/browser/"],
    [join(webRoot, "vendor/uPlot.esm.js"), "run `npm ci` in web/ (it copies uPlot into web/vendor/)"],
    [chromiumPath, "install Debian's chromium"],
  ];
  const missing = needed.filter(([path]) => !existsSync(path)).map(([path, fix]) => `${path} is missing: ${fix}`);
  if (missing.length) throw new Error(missing.join("\n"));
}

/** Starts biped-server with the demo run (../support/server.mjs); `args` are further flags. */
export const startServer = ({ port = 0, args = [] } = {}) => startBipedServer({ port, demoRun: true, args });

/** A JSON client of the WebSocket API, as a script would use it. */
export class ApiClient {
  /** `token`: the server's access token, sent as `Authorization: Bearer`. */
  static async connect(port, { token = "" } = {}) {
    const headers = token ? { Authorization: `Bearer ${token}` } : {};
    const client = new ApiClient(new WebSocket(`ws://127.0.0.1:${port}/ws`, { headers }));
    await new Promise((resolve, reject) => { client.ws.once("open", resolve); client.ws.once("error", reject); });
    return client;
  }

  constructor(ws) {
    this.ws = ws;
    this.nextId = 1;
    this.pending = new Map();
    this.frames = new Map();   // subscriptionId -> frames
    this.events = new Map();   // subscriptionId -> events
    this.analyses = new Map(); // analysisId -> {progress: [AnalysisProgress], result}
    ws.on("message", (data) => {
      const message = JSON.parse(data.toString());
      if (message.frame) push(this.frames, message.frame.subscriptionId, message.frame);
      else if (message.event) push(this.events, message.event.subscriptionId, message.event);
      else if (message.analysisProgress) this.analysis(message.analysisProgress.analysisId).progress.push(message.analysisProgress);
      else if (message.analysisResult) this.analysis(message.analysisResult.analysisId).result = message.analysisResult;
      const waiting = this.pending.get(message.requestId);
      if (waiting) { this.pending.delete(message.requestId); waiting(message); }
    });
  }

  /** Sends one request; resolves with the whole reply (`{error}` included, not thrown). */
  request(type, body = {}) {
    const requestId = `t${this.nextId++}`;
    this.ws.send(JSON.stringify({ requestId, [type]: body }));
    return new Promise((resolve) => this.pending.set(requestId, resolve));
  }

  async getRun(runId) {
    const reply = await this.request("getRun", { runId });
    if (!reply.run) throw new Error(`getRun ${runId}: ${JSON.stringify(reply.error)}`);
    return reply.run.run;
  }

  /** `extra`: more of the SubscribeRequest, e.g. {fromSimTime: 0} for the run's past first. */
  async subscribe(runId, maxRateHz, extra = {}) {
    const reply = await this.request("subscribe", { runId, maxRateHz, ...extra });
    if (!reply.subscribed) throw new Error(`subscribe ${runId}: ${JSON.stringify(reply.error)}`);
    const id = reply.subscribed.subscriptionId;
    // the messages of one read may all be handled before this line runs: keep any already here
    if (!this.frames.has(id)) this.frames.set(id, []);
    if (!this.events.has(id)) this.events.set(id, []);
    return { id, frames: () => this.frames.get(id), events: () => this.events.get(id) };
  }

  analysis(id) {
    if (!this.analyses.has(id)) this.analyses.set(id, { progress: [], result: null });
    return this.analyses.get(id);
  }

  /**
   * Runs an AnalyzeRequest to its end: {started, progress, result}, or {error} when refused.
   */
  async analyze(body, { timeoutMs = 120000 } = {}) {
    const reply = await this.request("analyze", body);
    if (!reply.analysisStarted) return { error: reply.error };
    const id = reply.analysisStarted.analysisId;
    const result = await waitFor(() => this.analysis(id).result, { timeoutMs, what: `the result of analysis ${id}` });
    return { started: reply.analysisStarted, progress: this.analysis(id).progress, result };
  }

  close() { this.ws.close(); }
}

function push(map, key, value) {
  if (!map.has(key)) map.set(key, []);
  const list = map.get(key);
  list.push(value);
  if (list.length > 20000) list.splice(0, 10000);
}

export function paramValue(run, key) {
  const p = (run.params || []).find((x) => x.key === key);
  return p ? (p.text ?? p.number ?? 0) : undefined;
}

const chromiumArgs = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
  "--disable-background-networking", "--disable-component-update", "--disable-sync"];

/** Debian's Chromium with a fresh profile; console errors and page errors are collected. */
export async function openBrowser({ width = 1400, height = 1000 } = {}) {
  const profile = mkdtempSync(join(tmpdir(), "biped-chromium-"));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: chromiumPath, headless: true, args: chromiumArgs, viewport: { width, height },
  });
  const page = context.pages()[0] || await context.newPage();
  const consoleErrors = watchConsole(page);
  return {
    context, page, consoleErrors,
    /** Another tab of the same browser (its own sessionStorage) and its console errors. */
    async newTab() {
      const tab = await context.newPage();
      return { page: tab, consoleErrors: watchConsole(tab) };
    },
    async close() { await context.close(); rmSync(profile, { recursive: true, force: true }); },
  };
}

/** The console errors and page errors of `page`, as they come. */
function watchConsole(page) {
  const errors = [];
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(`page error: ${e.message}`));
  return errors;
}

/** Saves a screenshot of the page (or of a locator) as a test artefact; returns its path and bytes. */
export async function snap(target, name, options = {}) {
  const path = join(artifactDir, `${name}.png`);
  const bytes = await target.screenshot({ path, ...options });
  return { path, bytes };
}
