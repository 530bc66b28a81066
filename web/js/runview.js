// One run on screen: its status line, where it came from, controls, downloads, the drawn runner,
// the live plots, the table of its last steps and the steering panel. The app routes the run's
// stream here; the pane keeps only the newest frame for drawing, feeds every frame to the plots,
// and draws from the animation frame. The server's demo run is read-only (only its operator
// steers it): the pane shows it without controls and offers a fork, a copy this page may steer.
import { Figure } from "./figure.js";
import { RunPlots } from "./plots.js";
import { SteerPanel } from "./steer.js";
import { StepTable } from "./steptable.js";
import { h, statusName, pacingName, fixed } from "./dom.js";
import { withToken } from "./access.js";

const SHORT_NAMES = { stance_force: "R", leg_extension: "Δl", target_speed: "v target" };
const FRAME_RATE_HZ = 100;  // enough samples to trace each 0.1 s stance in the GRF plot

export class RunView {
  /**
   * @param {string} name "a" or "b", used in element ids
   * @param {{connection, params: object[], stepMetrics?: object[], onClose?: () => void,
   *          onFork: (runId: string) => Promise}} app
   */
  constructor(name, app) {
    this.name = name;
    this.app = app;
    this.runId = null;
    this.subscriptionId = null;
    this.run = null;
    this.refusedAsDemo = false;  // a control of this run was refused as the demo's (forbidden)
    this.frame = null;
    this.frameDirty = false;
    this.labels = new Map(app.params.map((p) => [p.key, p]));

    const field = (key, label) => h("div", { class: "stat" }, h("dt", {}, label), h("dd", { "data-field": key }, "–"));
    this.statusList = h("dl", { class: "stats" },
      field("runId", "run"), field("scenario", "scenario"), field("status", "status"),
      field("simTime", "sim time"), field("pacing", "pacing"), field("steps", "steps"),
      field("meanSpeed", "mean speed"), field("eri", "last ERI"), field("controller", "controller"),
      field("stance_force", "R"), field("leg_extension", "Δl"), field("outcome", "outcome"));
    this.values = new Map();  // the run's current parameter values, from its RunInfo and changes
    const button = (label, action, extra = {}) => h("button", { type: "button", "data-action": action, onclick: () => this.control(action), ...extra }, label);
    this.stepTicks = h("input", { type: "number", min: 1, max: 60000, value: 10, "aria-label": "ticks per step (1 ms each)", class: "ticks" });
    this.csvLink = h("a", { class: "download", "data-download": "csv", download: true }, "CSV");
    this.summaryLink = h("a", { class: "download", "data-download": "summary", download: true }, "summary");
    this.message = h("p", { class: "pane-message", role: "alert" });
    this.forkButton = h("button", { type: "button", class: "primary", "data-action": "fork", onclick: () => this.fork() }, "Fork: steer a copy");
    this.originText = h("span", { class: "origin-text" });
    this.origin = h("p", { class: "run-origin", "data-origin": "", hidden: true }, this.originText, " ", this.forkButton);
    this.canvas = h("canvas", { class: "figure", "aria-label": "the runner" });
    this.figure = new Figure(this.canvas);
    const plotHost = h("div", { class: "plots" });
    this.steer = new SteerPanel(app.params, (key, value) => this.setParam(key, value));
    this.steps = new StepTable(app.stepMetrics);
    this.element = h("section", { class: "pane", id: `pane-${name}`, "data-pane": name },
      h("header", { class: "pane-head" },
        h("h2", {}, name === "a" ? "Run" : "Compared run"),
        app.onClose ? h("button", { type: "button", class: "close", "aria-label": "close this pane", onclick: app.onClose }, "×") : null),
      this.statusList,
      this.origin,
      h("div", { class: "controls" },
        h("span", { class: "run-controls" },
          button("Pause", "pause"), button("Resume", "resume"),
          h("span", { class: "step" }, button("Step", "step"), this.stepTicks, h("span", { class: "unit" }, "ms")),
          button("Reset", "reset"), button("Stop", "stop")),
        h("span", { class: "downloads" }, "download: ", this.csvLink, " ", this.summaryLink)),
      this.message,
      this.canvas,
      h("div", { class: "pane-body" }, plotHost, this.steps.element, this.steer.element));
    this.plots = new RunPlots(plotHost);
  }

  /** Shows `runId`: subscribes to its stream (and drops the previous one). */
  async open(runId) {
    const connection = this.app.connection;
    if (this.subscriptionId) {
      const old = this.subscriptionId;
      this.subscriptionId = null;
      connection.request("unsubscribe", { subscriptionId: old }).catch(() => {});
    }
    if (this.runId !== runId) {
      this.values.clear();
      this.run = null;
      this.refusedAsDemo = false;
      this.plots.reset();
      this.steps.reset();
      this.steer.clearNotes();
      this.frame = null;
      this.frameDirty = true;
      delete this.canvas.dataset.drawn;
    }
    this.runId = runId;
    this.element.dataset.runId = runId;
    // the links carry the access token, if any (a download cannot send a header)
    this.csvLink.href = withToken(`/runs/${encodeURIComponent(runId)}/trajectory.csv`);
    this.summaryLink.href = withToken(`/runs/${encodeURIComponent(runId)}/summary.json`);
    this.csvLink.setAttribute("download", `${runId}-trajectory.csv`);
    this.summaryLink.setAttribute("download", `${runId}-summary.json`);
    this.say("");
    const shownUpTo = this.runId === runId ? (this.frame?.simTime ?? 0) : 0;
    const reply = await connection.request("subscribe", { runId, maxRateHz: FRAME_RATE_HZ });
    this.subscriptionId = reply.subscriptionId;
    // run ids start again at r1 when the server restarts: the same id, earlier in time and not
    // reset by anyone, is another run
    if ((reply.run.simTime ?? 0) + 1e-9 < shownUpTo) {
      this.plots.reset();
      this.steps.reset();
      this.steer.clearNotes();
      this.values.clear();
      this.frame = null;
      this.say(`The server restarted: ${runId} is a new run now (it was at t = ${shownUpTo.toFixed(1)} s).`, "info");
    }
    this.setRun(reply.run);
    if (reply.run.lastStep && this.plots.eri.length === 0) this.plots.addTouchdown(reply.run.lastStep, null);
    this.steps.add(reply.run.lastStep);
    return reply;
  }

  /** A full RunInfo replaces what is shown; an event's `partial` update merges into it. */
  setRun(run, partial = false) {
    this.run = partial ? { ...this.run, ...run } : { ...run };
    if (run.params) {
      for (const p of run.params) this.values.set(p.key, p.text ?? p.number ?? 0);
      this.steer.setValues(run.params);
      const target = run.params.find((p) => p.key === "target_speed");
      if (target) this.plots.setTargetSpeed(target.number ?? 0);
      const controller = run.params.find((p) => p.key === "controller");
      if (controller) this.plots.setRegulated(controller.text === "regulated");
    }
    this.showStatus();
  }

  showStatus() {
    const run = this.run || {};
    const set = (key, text) => { this.statusList.querySelector(`[data-field="${key}"]`).textContent = text; };
    set("runId", run.runId ?? "–");
    set("scenario", run.scenario ?? "–");
    set("status", statusName(run.status));
    set("pacing", run.pacing ? pacingName(run) : "–");
    set("simTime", `${fixed(this.frame?.simTime ?? run.simTime ?? 0, 3)} s${run.durationS ? ` of ${run.durationS} s` : ""}`);
    set("steps", String(this.frame?.steps ?? run.stepCount ?? 0));
    set("meanSpeed", `${fixed(run.meanSpeed, 3)} m/s`);
    const steps = this.frame?.steps ?? run.stepCount ?? 0;
    set("eri", steps > 0 ? fixed(this.frame?.eri ?? run.lastStep?.eri, 4) : "–");
    const value = (key, unit) => {
      if (!this.values.has(key)) return "–";
      const v = this.values.get(key);
      return `${typeof v === "number" ? Number(v.toPrecision(6)) : v}${unit}`;
    };
    set("controller", value("controller", ""));
    set("stance_force", value("stance_force", " N"));
    set("leg_extension", value("leg_extension", " m"));
    set("outcome", run.status === "RUN_STATUS_FALLEN" ? `fell: ${run.outcome || "?"}` : run.outcome || "–");
    this.element.dataset.status = statusName(run.status);
    this.showOrigin(run);
  }

  /** The demo (read-only, with the fork offered) or the run a fork was copied from. */
  showOrigin(run) {
    const readOnly = run.demo === true || this.refusedAsDemo;
    this.element.toggleAttribute("data-read-only", readOnly);
    this.forkButton.hidden = !readOnly;
    if (readOnly) {
      this.originText.textContent = run.demo === true
        ? `${run.runId} is the server's demo run: anyone may watch it, only its operator may steer it.`
        : `${run.runId ?? this.runId} may only be watched from here.`;
    } else if (run.forkedFrom) {
      this.originText.textContent = `fork of ${run.forkedFrom} at ${fixed(run.forkedAtSimTime ?? 0, 1)} s`;
    } else {
      this.originText.textContent = "";
    }
    this.origin.hidden = this.originText.textContent === "";
  }

  /** Forks this (read-only) run; the fork opens in this pane. */
  async fork() {
    this.forkButton.disabled = true;
    this.say(`forking ${this.runId}…`, "info");
    try {
      await this.app.onFork(this.runId);
    } catch (error) {
      this.say(`fork refused: ${error.message}${error.code ? ` (${error.code})` : ""}`);
    } finally {
      this.forkButton.disabled = false;
    }
  }

  // A refusal because only the demo's operator may steer it: said plainly, and the pane turns
  // read-only with the fork offered (the server's answer is the last word on who may steer).
  refusedSteering(what, error) {
    this.refusedAsDemo = true;
    this.showStatus();
    this.say(`${what} refused (${error.code}): ${this.runId} is the server's demo run, which only its operator may steer. Fork it to steer a copy of your own.`);
  }

  say(text, kind = "error") {
    this.message.textContent = text;
    this.message.className = `pane-message ${text ? kind : ""}`;
  }

  async control(action) {
    const body = { runId: this.runId, action: `CONTROL_ACTION_${action.toUpperCase()}` };
    if (action === "step") body.steps = Math.max(1, Math.min(60000, Math.round(Number(this.stepTicks.value) || 1)));
    try {
      const reply = await this.app.connection.request("controlRun", body);
      this.setRun(reply.run);
      this.say("");
    } catch (error) {
      if (error.code === "forbidden") this.refusedSteering(action, error);
      else this.say(`${action} refused: ${error.message}${error.code ? ` (${error.code})` : ""}`);
    }
  }

  async setParam(key, value) {
    const param = this.labels.get(key);
    const entry = param?.isChoice ? { key, text: String(value) } : { key, number: value };
    if (!param?.isChoice && !Number.isFinite(value)) throw new Error(`${key}: enter a number`);
    try {
      return await this.app.connection.request("setParams", { runId: this.runId, params: [entry] });
    } catch (error) {
      if (error.code === "forbidden") this.refusedSteering(`the change of ${key}`, error);
      throw error;
    }
  }

  // stream messages of this pane's subscription
  onFrame(frame) {
    // proto3 JSON leaves out zero values: the first frame of a run has no simTime at all
    frame.simTime ??= 0; frame.seq ??= 0; frame.steps ??= 0; frame.eri ??= 0;
    this.frame = frame;
    this.frameDirty = true;
    this.plots.addFrame(frame);
  }

  onEvent(event) {
    event.simTime ??= 0;
    switch (event.type) {
      case "EVENT_TYPE_TOUCHDOWN": {
        // CM x at the touchdown, from the newest frame carried forward at its velocity
        const f = this.frame;
        const x = f ? (f.cm?.x ?? 0) + (f.cmVelocity?.x ?? 0) * (event.simTime - f.simTime) : null;
        if (event.step) this.plots.addTouchdown(event.step, x);
        this.steps.add(event.step);
        break;
      }
      case "EVENT_TYPE_LIFTOFF":
      case "EVENT_TYPE_STEP_COMPLETE":
        this.steps.add(event.step);
        break;
      case "EVENT_TYPE_PARAM_CHANGE": {
        const param = this.labels.get(event.key);
        const value = event.value ?? 0;
        const shown = param?.isChoice ? (param.choices?.[value] ?? value) : Number(value.toPrecision(6));
        this.plots.addMark(event.simTime ?? 0, `${SHORT_NAMES[event.key] || event.key} = ${shown}`);
        this.steer.setValues([{ key: event.key, value: shown }]);
        this.values.set(event.key, shown);
        this.showStatus();
        if (event.key === "target_speed") this.plots.setTargetSpeed(value);
        if (event.key === "controller") this.plots.setRegulated(shown === "regulated");
        break;
      }
      case "EVENT_TYPE_RESET":
        this.plots.reset();
        this.steps.reset();
        this.frame = null;
        this.setRun({ status: "RUN_STATUS_RUNNING", simTime: 0, outcome: "" }, true);
        this.refresh();
        break;
      case "EVENT_TYPE_PAUSED": this.setRun({ status: "RUN_STATUS_PAUSED" }, true); break;
      case "EVENT_TYPE_RESUMED": this.setRun({ status: "RUN_STATUS_RUNNING" }, true); break;
      case "EVENT_TYPE_FINISHED":
        this.setRun({ status: "RUN_STATUS_FINISHED" }, true);
        this.backfill();
        break;
      case "EVENT_TYPE_STOPPED":
        this.setRun({ status: "RUN_STATUS_STOPPED", outcome: event.reason || "" }, true);
        this.backfill();
        break;
      case "EVENT_TYPE_FALL":
        this.setRun({ status: "RUN_STATUS_FALLEN", outcome: event.reason || "" }, true);
        this.say(`The runner fell at t = ${fixed(event.simTime, 3)} s: ${event.reason}.`, "info");
        this.backfill();
        break;
      case "EVENT_TYPE_DELETED":
        this.subscriptionId = null;
        this.say(`Run ${this.runId} was deleted on the server.`, "info");
        break;
      default:
        break;
    }
  }

  /**
   * A run faster than the connection loses frames (newest wins). Once it has ended, its plots of
   * frames are redrawn from the run's recording (the trajectory download) at the stream's rate.
   */
  async backfill() {
    if (!this.frame?.missed || this.frame.simTime > 600) return;
    const runId = this.runId;
    const response = await fetch(this.csvLink.href).catch(() => null);
    if (!response?.ok || runId !== this.runId) return;
    const [header, ...rows] = (await response.text()).trim().split("\n");
    const col = Object.fromEntries(header.split(",").map((name, i) => [name, i]));
    const every = Math.max(1, Math.round(1000 / FRAME_RATE_HZ));
    const frames = [];
    rows.forEach((line, i) => {
      if (i % every) return;
      const v = line.split(",");
      const num = (name) => Number(v[col[name]]);
      const stance = v[col.phase] === "stance";
      frames.push({ simTime: num("t"), cm: { x: num("x"), z: num("z") }, cmVelocity: { x: num("vx"), z: num("vz") },
                    phase: stance ? "PHASE_STANCE" : "PHASE_FLIGHT", stanceLeg: 0,
                    legAngle: [num("leg_angle")], grf: { x: num("grf_x"), z: num("grf_z") } });
    });
    this.plots.replaceFrames(frames);
    const before = this.message.textContent;
    this.say(`${before} This run was faster than the connection (${this.frame.missed} frames skipped live); its plots are redrawn from the run's recording.`.trim(), "info");
  }

  /** Re-reads the run's state (status, mean speed, params) from the server. */
  async refresh() {
    if (!this.runId) return;
    try {
      const reply = await this.app.connection.request("getRun", { runId: this.runId });
      this.setRun(reply.run);
    } catch (error) {
      if (error.code !== "disconnected") this.say(`${this.runId}: ${error.message}`);
    }
  }

  /** Called from requestAnimationFrame. */
  render() {
    if (this.frameDirty) {
      this.frameDirty = false;
      this.figure.draw(this.frame);
      const d = this.frame && this.figure.drawn;
      if (d) this.canvas.dataset.drawn = JSON.stringify({ simTime: d.simTime, seq: d.seq, cm: d.cm, cmPx: d.cmPx, grfPx: d.grfPx, scale: d.scale, groundY: d.groundY, steps: this.frame.steps ?? 0, eriPoints: this.plots.eri.length });
      this.showStatus();
    }
    this.plots.render();
    this.steps.render();
  }
}
