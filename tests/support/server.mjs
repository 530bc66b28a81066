// The Node tests' shared fixtures (browser, MCAP, Foxglove): a real biped-server process on a
// loopback port, and a poll with a deadline. Node's own modules only, so each suite's
// node_modules serves it.
import { spawn } from "node:child_process";
import { existsSync, mkdtempSync, readFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
export const serverPath = process.env.BIPED_SERVER_PATH || resolve(here, "../../build/server/biped-server");
export const webRoot = process.env.BIPED_WEB_ROOT || resolve(here, "../../web");

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

/**
 * Polls `probe` (sync or async; done when it returns a truthy value) until it succeeds or
 * `timeoutMs` passes; a probe that throws is tried again, and its last error is in the timeout's
 * message.
 */
export async function waitFor(probe, { timeoutMs = 20000, intervalMs = 50, what = "condition" } = {}) {
  const deadline = Date.now() + timeoutMs;
  let last;
  for (;;) {
    try { last = await probe(); } catch (error) { last = error; }
    if (last && !(last instanceof Error)) return last;
    if (Date.now() > deadline) throw new Error(`timed out waiting for ${what}${last instanceof Error ? `: ${last.message}` : ""}`);
    await sleep(intervalMs);
  }
}

/** The environment's access and recording settings: a test's server takes them only from its flags. */
const kSettingsFromEnvironment = ["BIPED_TOKEN", "BIPED_TOKEN_FILE", "BIPED_ALLOWED_ORIGINS", "BIPED_DATA_DIR"];

/**
 * Starts biped-server on `port` (0: a free one) with the demo run or without it and further
 * flags `args`; resolves once it answers /healthz. `stop()` ends it with SIGTERM (SIGKILL after
 * 8 s), `kill9()` with SIGKILL, `alive()` tells whether it still runs.
 */
export async function startServer({ port = 0, demoRun = false, args = [] } = {}) {
  if (!existsSync(serverPath)) throw new Error(`biped-server not found at ${serverPath} (set BIPED_SERVER_PATH)`);
  const dir = mkdtempSync(join(tmpdir(), "biped-test-server-"));
  const portFile = join(dir, "port");
  const env = { ...process.env };
  for (const name of kSettingsFromEnvironment) delete env[name];
  const child = spawn(serverPath, ["--port", String(port), "--port-file", portFile, "--web-root", webRoot,
                                   "--demo-run", String(demoRun), "--log-level", "warn", "--shutdown-timeout", "2",
                                   ...args],
                      { stdio: ["ignore", "inherit", "inherit"], env });
  let exited = false;
  const gone = new Promise((r) => child.once("exit", () => { exited = true; r(); }));
  const bound = await waitFor(() => {
    if (exited) throw new Error("biped-server exited during start-up");
    return existsSync(portFile) && Number(readFileSync(portFile, "utf8").trim());
  }, { what: "biped-server's port file" });
  await waitFor(async () => (await fetch(`http://127.0.0.1:${bound}/healthz`)).ok, { what: "/healthz" });
  const end = async (signal) => {
    if (!exited) {
      child.kill(signal);
      let timer;
      await Promise.race([gone, new Promise((r) => { timer = setTimeout(r, 8000); })]);
      clearTimeout(timer);
      if (!exited) { child.kill("SIGKILL"); await gone; }
    }
    rmSync(dir, { recursive: true, force: true });
  };
  return {
    port: bound,
    url: `http://127.0.0.1:${bound}/`,
    alive: () => !exited,
    stop: () => end("SIGTERM"),
    kill9: () => end("SIGKILL"),
  };
}
