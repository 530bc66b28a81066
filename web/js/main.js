// The viewer: connects to the server that served the page, asks for its hello (scenarios,
// parameters, the demo run), opens the demo run, and keeps the run list current. Streams are
// routed to the pane that subscribed; everything visible is drawn from one animation-frame loop.
// A server that needs an access token gets it from the address, this tab's storage or the form.
// Every hello presents the page's owner token, so the runs the page made stay its own across
// reloads and reconnects; the demo run is only watched, and forked to be steered.
import { Connection } from "./connection.js";
import { loadToken, setToken, hasToken, socketAddress, tokenRefused, TokenForm } from "./access.js";
import { loadOwnerToken, keepOwnerToken, forgetOwnerToken } from "./owner.js";
import { RunView } from "./runview.js";
import { StartForm } from "./startform.js";
import { AnalysisPane } from "./analysis.js";
import { h, statusName, pacingName, fixed } from "./dom.js";
import { applicableActions } from "./controls.js";

const connectionBadge = document.getElementById("connection");
const connectionDetail = document.getElementById("connection-detail");
const serverMessages = document.getElementById("server-messages");
const panesHost = document.getElementById("panes");
const runsBody = document.querySelector("#runs tbody");
const formHost = document.getElementById("form-host");
const analysisSection = document.getElementById("analysis");
const analysisToggle = document.getElementById("analysis-toggle");

const app = {
  connection: null,
  hello: null,
  panes: { a: null, b: null },
  analysis: null,  // the gait-analysis pane, made with the first hello
  wanted: { a: null, b: null },  // the run each pane shows, kept across reconnects
  form: null,
  instance: null,  // the hello's serverInstanceId: which start of the server the page talks to
};

// The runs the panes show, with the server start that created each (RunInfo.serverInstanceId),
// kept for this tab: a reload, or a reconnect to a restarted server, re-attaches a pane only to
// the very run it showed, never to another run that reuses its id.
const SHOWN_KEY = "biped.shownRuns";
const shown = (() => { try { return JSON.parse(sessionStorage.getItem(SHOWN_KEY) || "{}") || {}; } catch { return {}; } })();
function noteShown(name, run) {
  if (run) shown[name] = { runId: run.runId, instance: run.serverInstanceId || "", demo: Boolean(run.demo) };
  else delete shown[name];
  try { sessionStorage.setItem(SHOWN_KEY, JSON.stringify(shown)); } catch { /* kept in memory */ }
}

// the runs this tab started: the ones a new run from the form may stop when it replaces them
const CREATED_KEY = "biped.createdRuns";
const created = new Set((() => { try { return JSON.parse(sessionStorage.getItem(CREATED_KEY) || "[]"); } catch { return []; } })());
function noteCreated(runId) {
  created.add(runId);
  try { sessionStorage.setItem(CREATED_KEY, JSON.stringify([...created].slice(-200))); } catch { /* kept in memory */ }
}
// which server start those run ids belong to: another start's ids name other runs
const INSTANCE_KEY = "biped.serverInstance";
function restartedSince(instance) {
  let kept = app.instance;
  if (kept == null) { try { kept = sessionStorage.getItem(INSTANCE_KEY); } catch { kept = null; } }
  app.instance = instance;
  try { sessionStorage.setItem(INSTANCE_KEY, instance); } catch { /* kept in memory */ }
  if (!kept || !instance || kept === instance) return false;
  created.clear();
  try { sessionStorage.removeItem(CREATED_KEY); } catch { /* nothing kept */ }
  return true;
}

loadToken();  // first: it takes the token out of the address
const query = new URLSearchParams(location.search);
const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;

// entering a token keeps it for this tab and connects with it at once
const tokenForm = new TokenForm((token) => { setToken(token); app.connection.reconnect(); });
connectionBadge.closest("header").append(tokenForm.element);

app.connection = new Connection(() => socketAddress(wsUrl), {
  onState(state, detail) {
    connectionBadge.textContent = state;
    connectionBadge.dataset.state = state;
    document.body.dataset.connection = state;
    connectionDetail.textContent = detail;
    if (state === "token needed") tokenForm.show(hasToken()); else tokenForm.hide();
    app.analysis?.connectionChanged(state);
  },
  onOpen: () => start().catch((error) => showServerMessage(`could not start: ${error.message}`)),
  onStream: dispatch,
  tokenRefused,
});

function showServerMessage(text) {
  const item = h("li", {}, h("time", {}, new Date().toLocaleTimeString()), " ", text);
  serverMessages.prepend(item);
  while (serverMessages.children.length > 6) serverMessages.lastChild.remove();
}

// the one dispatcher of stream messages
function dispatch(message) {
  if (message.frame) paneOf(message.frame.subscriptionId)?.onFrame(message.frame);
  else if (message.event) {
    const pane = paneOf(message.event.subscriptionId);
    pane?.onEvent(message.event);
    if (["EVENT_TYPE_FALL", "EVENT_TYPE_FINISHED", "EVENT_TYPE_STOPPED", "EVENT_TYPE_RESET", "EVENT_TYPE_DELETED", "EVENT_TYPE_PAUSED", "EVENT_TYPE_RESUMED"].includes(message.event.type)) refreshRuns();
  } else if (message.analysisProgress || message.analysisResult) {
    app.analysis?.onStream(message);
  } else if (message.error) {
    showServerMessage(`server error ${message.error.code}: ${message.error.message}`);
  }
}

function paneOf(subscriptionId) {
  return Object.values(app.panes).find((p) => p && p.subscriptionId === subscriptionId);
}

// The hello, presenting the owner token kept for this origin (the server issues one the first
// time); a kept token the server refuses is forgotten and the page takes a new one.
async function sayHello() {
  const kept = loadOwnerToken();
  let hello;
  try {
    hello = await app.connection.request("hello", { clientName: "biped viewer", ...(kept ? { ownerToken: kept } : {}) });
  } catch (error) {
    if (!kept || error.field !== "hello.ownerToken") throw error;
    forgetOwnerToken();
    showServerMessage(`The server refused this page's owner token (${error.message}); the runs it owned are not this page's any more.`);
    hello = await app.connection.request("hello", { clientName: "biped viewer" });
  }
  keepOwnerToken(hello.ownerToken);
  return hello;
}

async function start() {
  const hello = await sayHello();
  const firstTime = !app.hello;
  app.hello = hello;
  const restarted = restartedSince(hello.serverInstanceId || "");
  if (restarted) showServerMessage("The server restarted since this page last talked to it: its run ids may name other runs now.");
  document.getElementById("server-version").textContent = `${hello.schemaVersion} · server ${hello.serverVersion}`;
  if (firstTime) {
    for (const p of hello.params || []) if (p.unit === "1") p.unit = "";  // unitless: no unit shown
    // R must exceed the body's weight: its slider and field start above it
    const weight = hello.model?.weightN;
    const r = (hello.params || []).find((p) => p.key === "stance_force");
    if (weight && r && (r.min ?? 0) < weight) { r.min = weight; r.minExclusive = true; }
    app.params = hello.params;
    app.stepMetrics = hello.stepMetrics;
    app.maxRateHz = hello.limits?.maxRateHz;
    app.limits = hello.limits;
    app.model = hello.model;
    const form = new StartForm(hello, createRun);
    app.form = form;
    formHost.replaceChildren(form.element);
    app.analysis = new AnalysisPane(hello, app.connection);
    document.getElementById("analysis-host").replaceChildren(app.analysis.element);
    analysisToggle.disabled = false;
    app.panes.a = new RunView("a", paneContext("a"));
    panesHost.append(app.panes.a.element);
    app.wanted.a = query.get("run") || hello.demoRunId;
    if (query.get("compare")) app.wanted.b = query.get("compare");
    // what this tab showed before a reload: only the runs the address still names
    for (const name of ["a", "b"]) if (shown[name] && shown[name].runId !== app.wanted[name]) noteShown(name, null);
  }
  // a reconnect: what only said the connection was lost is stale now
  for (const pane of Object.values(app.panes)) {
    if (!pane) continue;
    if (/not connected|connection to the server lost/.test(pane.message.textContent)) pane.say("");
    pane.steer.clearDisconnected();
  }
  if (app.form && /not connected|connection to the server lost/.test(app.form.status.textContent)) {
    app.form.status.textContent = "";
    app.form.status.className = "form-status";
  }
  // the start form's controller: the demo run's, so a new run is driven as the demo is
  if (hello.demoRunId) {
    app.connection.request("getRun", { runId: hello.demoRunId }).then(({ run }) => {
      const controller = (run.params || []).find((p) => p.key === "controller");
      if (controller?.text) app.form?.setDefaultController(controller.text);
    }).catch(() => {});
  }
  // (re)subscribe every pane; a run the restarted server no longer has falls back to the demo
  if (!app.wanted.a) app.panes.a.say("The server keeps no demo run: start a run, or open one from the list.", "info");
  for (const name of ["a", "b"]) {
    const runId = app.wanted[name];
    if (!runId) continue;
    const other = await anotherRunNow(name, runId, hello);
    if (other) {
      const was = `The server restarted: the run ${runId} this pane showed was its previous start's, and ${other}`;
      if (name === "b") {
        closeCompare();
        const text = `${was}; the compare pane is closed.`;
        showServerMessage(text);
        app.panes.a?.say(`${app.panes.a.message.textContent} ${text}`.trim(), "info");
      } else if (hello.demoRunId) {
        await openIn("a", hello.demoRunId);
        app.panes.a.say(`${was}; showing this server's demo run ${hello.demoRunId}.`, "info");
      } else {
        app.panes.a.say(`${was}; start a run, or open one from the list.`, "info");
      }
      continue;
    }
    await openIn(name, runId).catch(async (error) => {
      if (error.code === "unknown_run" && name === "b") {
        closeCompare();
        showServerMessage(`The compared run ${runId} is not on the server any more (it restarted or forgot it).`);
      } else if (error.code === "unknown_run" && hello.demoRunId) {
        await openIn(name, hello.demoRunId);
        app.panes[name].say(`Run ${runId} is not on the server any more (it restarted or forgot it); showing the demo run ${hello.demoRunId}.`, "info");
      } else showServerMessage(`cannot open ${runId}: ${error.message}`);
    });
  }
  // a restarted server's fallback may have put the compared run in the main pane too
  if (app.panes.b && app.wanted.b && app.wanted.a === app.wanted.b) {
    closeCompare();
    app.panes.a.say(`${app.panes.a.message.textContent} The compare pane showed the same run and is closed.`.trim(), "info");
  }
  refreshRuns();
}

// After a restart, whether `runId` (the run pane `name` showed) is another run on this server:
// a description of what it is now, or "" when it is the same run (or nothing says otherwise).
// The old server's demo gives way to the new one's without a word: it is the demo either way.
async function anotherRunNow(name, runId, hello) {
  const kept = shown[name];
  if (!kept || kept.runId !== runId || !kept.instance || kept.instance === hello.serverInstanceId) return "";
  let run;
  try {
    run = (await app.connection.request("getRun", { runId })).run;
  } catch (error) {
    if (error.code !== "unknown_run") throw error;
    return kept.demo ? "" : `this server has no run ${runId}`;
  }
  // a run recorded by the earlier start and read back by this one is the same run
  if (run.serverInstanceId === kept.instance) return "";
  if (kept.demo && run.demo) return "";
  return `this server's ${runId} is another run (not opened)`;
}

// What a pane needs of the app: the connection, the server's lists, and forking into itself.
function paneContext(name) {
  return { connection: app.connection, params: app.params, stepMetrics: app.stepMetrics, maxRateHz: app.maxRateHz,
           limits: app.limits, model: app.model,
           onFork: (runId) => forkInto(name, runId) };
}

function comparePane() {
  if (!app.panes.b) {
    app.panes.b = new RunView("b", { ...paneContext("b"), onClose: closeCompare });
    panesHost.append(app.panes.b.element);
    panesHost.classList.add("two");
  }
  return app.panes.b;
}

function closeCompare() {
  const pane = app.panes.b;
  if (!pane) return;
  if (pane.subscriptionId) app.connection.request("unsubscribe", { subscriptionId: pane.subscriptionId }).catch(() => {});
  pane.plots.resizeObserver.disconnect();
  pane.element.remove();
  app.panes.b = null;
  app.wanted.b = null;
  noteShown("b", null);
  panesHost.classList.remove("two");
  const url = new URL(location.href);
  url.searchParams.delete("compare");
  history.replaceState(null, "", url);
}

async function openIn(name, runId) {
  const pane = name === "b" ? comparePane() : app.panes.a;
  app.wanted[name] = runId;
  await pane.open(runId);
  if (pane.runId === runId) noteShown(name, pane.run);
  highlightRuns();
  // the address names the runs shown, so a reload or a shared link opens them again
  const url = new URL(location.href);
  url.searchParams.set("run", app.wanted.a || "");
  if (app.wanted.b) url.searchParams.set("compare", app.wanted.b); else url.searchParams.delete("compare");
  history.replaceState(null, "", url);
}

// A run starts paused at t = 0, is subscribed, and only then resumed (unless the user asked for
// it paused), so the plots get every frame and step even of a run faster than the page.
// The run it replaces in that pane is stopped, if this tab started it and it has not ended,
// unless `keepPrevious`.
async function createRun(body, target, { keepPrevious = true } = {}) {
  const previous = target === "b" ? app.panes.b?.run : app.panes.a?.run;
  const reply = await app.connection.request("createRun", { ...body, startPaused: true });
  const runId = reply.run.runId;
  noteCreated(runId);
  await openIn(target, runId);
  if (!keepPrevious && previous?.runId && previous.runId !== runId && created.has(previous.runId) && !previous.demo &&
      ["RUN_STATUS_RUNNING", "RUN_STATUS_PAUSED"].includes(previous.status)) {
    await app.connection.request("controlRun", { runId: previous.runId, action: "CONTROL_ACTION_STOP" })
      .then(() => showServerMessage(`Stopped ${previous.runId}, which ${runId} replaced (tick "keep the previous run going" to keep it).`))
      .catch((error) => showServerMessage(`could not stop ${previous.runId}: ${error.message}`));
  }
  if (!body.startPaused) {
    const resumed = await app.connection.request("controlRun", { runId, action: "CONTROL_ACTION_RESUME" });
    app.panes[target]?.setRun(resumed.run);
  }
  refreshRuns();
  return reply.run;
}

// A copy of the going run `runId` (the demo, which only its operator may steer), owned by this
// page and opened in the pane it was asked from, in place of the original.
function forkInto(name, runId) {
  return createRun({ forkOf: runId }, name, { keepPrevious: true });
}

// The gait-analysis pane opens above the runs (?analysis in the address keeps it open).
function showAnalysis(open) {
  analysisSection.hidden = !open;
  analysisToggle.setAttribute("aria-expanded", String(open));
  const url = new URL(location.href);
  if (open) url.searchParams.set("analysis", ""); else url.searchParams.delete("analysis");
  history.replaceState(null, "", url);
  if (open) { app.analysis?.resize(); document.getElementById("analysis-title").focus(); }
  else analysisToggle.focus();
}
analysisToggle.addEventListener("click", () => showAnalysis(analysisSection.hidden));
document.getElementById("analysis-close").addEventListener("click", () => showAnalysis(false));
if (query.has("analysis")) { analysisSection.hidden = false; analysisToggle.setAttribute("aria-expanded", "true"); }

let runsTimer = null;
async function refreshRuns() {
  clearTimeout(runsTimer);
  runsTimer = setTimeout(refreshRuns, 2000);
  if (app.connection.state !== "connected") return;
  let runs;
  try { runs = (await app.connection.request("listRuns", {})).runs || []; } catch { return; }
  runsBody.replaceChildren(...runs.map((run) => {
    const demo = run.demo || run.runId === app.hello?.demoRunId;
    const allowed = applicableActions(run.status, { demo });
    const controller = run.controller ?? "";
    return h("tr", { dataset: { runId: run.runId, status: statusName(run.status) } },
    h("td", {}, h("strong", {}, run.runId),
      demo ? h("small", { class: "demo-mark" }, " demo") : null,
      run.forkedFrom ? h("small", { class: "fork-mark" }, ` fork of ${run.forkedFrom}`) : null,
      h("div", { class: "actions" },
        h("button", { type: "button", "data-open": "a", onclick: () => openIn("a", run.runId).catch((e) => showServerMessage(e.message)) }, "open"),
        h("button", { type: "button", "data-open": "b", onclick: () => openIn("b", run.runId).catch((e) => showServerMessage(e.message)) }, "compare"),
        demo ? null : h("button", { type: "button", "data-run-action": "stop", disabled: !allowed.has("stop"), "aria-label": `stop ${run.runId}`,
                                    onclick: () => controlFromList(run.runId, "stop") }, "stop"),
        demo ? null : h("button", { type: "button", "data-run-action": "delete", disabled: !allowed.has("delete"), "aria-label": `delete ${run.runId}`,
                                    onclick: () => controlFromList(run.runId, "delete") }, "delete"))),
    h("td", {}, run.scenario, h("br"), h("small", { "data-controller": controller }, controller), changedParams(run)),
    h("td", {}, statusName(run.status), run.outcome ? h("small", {}, ` ${run.outcome}`) : null,
      h("br"), h("small", {}, pacingName(run))),
    h("td", { class: "num" }, `${fixed(run.simTime, 1)} s`, h("br"), h("small", {}, `${fixed(run.meanSpeed, 2)} m/s`)));
  }));
  highlightRuns();
  // the panes' runs are in the list (all but their params, which their streams keep current)
  for (const pane of Object.values(app.panes)) {
    if (!pane?.runId || "deleted" in pane.element.dataset) continue;
    const listed = runs.find((run) => run.runId === pane.runId);
    if (listed) pane.setRun(listed); else pane.refresh();
  }
}

// What sets a run apart, from listRuns' short form: its parameters that differ from the
// server's defaults (the controller is shown on its own), with their units.
function changedParams(run) {
  const changed = (run.changedParams || []).filter((p) => p.key !== "controller");
  if (!changed.length) return null;
  const unitOf = (key) => app.params?.find((p) => p.key === key)?.unit || "";
  const text = changed.map((p) => `${p.key} ${p.text ?? `${formatValue(p.number)}${unitOf(p.key) ? ` ${unitOf(p.key)}` : ""}`}`).join(", ");
  return h("small", { class: "changed-params", "data-changed-params": changed.map((p) => p.key).join(" "), title: `differs from the defaults: ${text}` }, h("br"), text);
}
function formatValue(v) { return typeof v === "number" ? String(Number(v.toPrecision(6))) : String(v ?? 0); }

// stop or delete a run from the list; a pane showing a deleted run is told by its stream
async function controlFromList(runId, action) {
  if (action === "delete" && !confirmDelete(runId)) return;
  try {
    await app.connection.request("controlRun", { runId, action: `CONTROL_ACTION_${action.toUpperCase()}` });
  } catch (error) {
    showServerMessage(`${action} ${runId} refused: ${error.message}${error.code ? ` (${error.code})` : ""}`);
  }
  refreshRuns();
}

// a deletion cannot be undone: asked once, unless the page was opened with ?noconfirm
function confirmDelete(runId) {
  if (query.has("noconfirm")) return true;
  return window.confirm(`Delete ${runId} on the server? Its downloads (and recording) go with it.`);
}

function highlightRuns() {
  for (const row of runsBody.children) {
    row.classList.toggle("shown-a", row.dataset.runId === app.panes.a?.runId);
    row.classList.toggle("shown-b", row.dataset.runId === app.panes.b?.runId);
  }
}

function frameLoop() {
  requestAnimationFrame(frameLoop);
  for (const pane of Object.values(app.panes)) {
    if (!pane) continue;
    try { pane.render(); } catch (error) { console.error(`drawing run ${pane.runId}:`, error); }
  }
}
requestAnimationFrame(frameLoop);
