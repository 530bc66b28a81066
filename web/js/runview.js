// One run on screen: its status line, where it came from, controls, downloads, the drawn runner,
// the live plots, the table of its last steps and the steering panel. The app routes the run's
// stream here; the pane keeps only the newest frame for drawing, feeds every frame to the plots,
// and draws from the animation frame. Opening a run asks the server for the past the plots show
// (history on join): the plots and the step table fill with it at once, the runner is drawn in
// its latest state once the past is in, and the live stream follows with no gap. The server's
// demo run is read-only (only its operator steers it): the pane shows it without controls and
// offers a fork, a copy this page may steer.
import { Figure } from "./figure.js";
import { RunPlots, PAST_S } from "./plots.js";
import { PushControl } from "./push.js";
import { SteerPanel } from "./steer.js";
import { StepTable } from "./steptable.js";
import { h, statusName, pacingName, fixed, setText, setProperty } from "./dom.js";
import { withToken } from "./access.js";
import { applicableActions, MAX_STEP_TICKS } from "./controls.js";
import { guardDownload } from "./downloads.js";

const SHORT_NAMES = { stance_force: "R", leg_extension: "Δl", target_speed: "v target" };
const FRAME_RATE_HZ = 100;  // enough samples to trace each 0.1 s stance in the GRF plot
const TICK_S = 0.001;       // the server's tick (hello's limits.tickS): a stream taken up again starts at the next one
const RECORDING_MAX_S = 600;  // longest recording whose trajectory download the pane reads
const READOUT_INTERVAL_MS = 100;  // the status readouts and the scrubber are brought up to date this often at most
const ENDED = ["RUN_STATUS_FINISHED", "RUN_STATUS_FALLEN", "RUN_STATUS_STOPPED", "RUN_STATUS_INTERRUPTED"];

export class RunView {
  /**
   * @param {string} name "a" or "b", used in element ids
   * @param {{connection, params: object[], stepMetrics?: object[], maxRateHz?: number,
   *          onClose?: () => void, onFork: (runId: string) => Promise}} app
   */
  constructor(name, app) {
    this.name = name;
    this.app = app;
    this.runId = null;
    this.subscriptionId = null;
    this.run = null;
    this.refusedAsDemo = false;  // a control of this run was refused as the demo's (forbidden)
    this.frame = null;        // the frame drawn
    this.newest = null;       // the newest frame streamed (the past's too)
    this.frameDirty = false;
    this.missed = 0;          // frames and events this subscription lost (newest wins)
    this.catchingUp = false;  // the run's past is streaming in, up to EVENT_TYPE_HISTORY_END
    this.pastFrom = 0;        // where that past begins, s
    this.held = null;         // the past replayed in place of what is shown, held until it is all in
    this.opening = 0;         // counts open() calls: an older one that finds it moved on gives up
    this.labels = new Map(app.params.map((p) => [p.key, p]));

    const field = (key, label) => h("div", { class: "stat" }, h("dt", {}, label), h("dd", { "data-field": key }, "–"));
    this.statusList = h("dl", { class: "stats" },
      field("runId", "run"), field("scenario", "scenario"), field("status", "status"),
      field("simTime", "sim time"), field("pacing", "pacing"), field("steps", "steps"),
      field("meanSpeed", "mean speed"), field("eri", "last ERI"), field("controller", "controller"),
      field("stance_force", "R"), field("leg_extension", "Δl"), field("outcome", "outcome"));
    this.values = new Map();  // the run's current parameter values, from its RunInfo and changes
    const button = (label, action, extra = {}) => h("button", { type: "button", "data-action": action, ...extra,
      onclick: (e) => this.control(e.currentTarget.dataset.action) }, label);
    this.tickS = app.limits?.tickS || TICK_S;
    this.maxStepTicks = app.limits?.maxStepTicks || MAX_STEP_TICKS;
    this.stepTicks = h("input", { type: "number", min: 1, max: this.maxStepTicks, value: 10, "aria-label": "ticks per step (1 ms each)", class: "ticks" });
    this.csvLink = h("a", { class: "download", "data-download": "csv", download: true }, "CSV");
    this.summaryLink = h("a", { class: "download", "data-download": "summary", download: true }, "summary");
    this.message = h("p", { class: "pane-message", role: "alert" });
    this.pastNote = h("p", { class: "past-note", "data-past-note": "", hidden: true });
    this.forkButton = h("button", { type: "button", class: "primary", "data-action": "fork", onclick: () => this.fork() }, "Fork: steer a copy");
    this.originText = h("span", { class: "origin-text" });
    this.origin = h("p", { class: "run-origin", "data-origin": "", hidden: true }, this.originText, " ", this.forkButton);
    this.canvas = h("canvas", { class: "figure", "aria-label": "the runner" });
    this.figure = new Figure(this.canvas, { torsoLength: app.model?.torsoCmDistanceM ? 2 * app.model.torsoCmDistanceM : undefined });
    // what was drawn last, for the tests, serialised only when asked
    this.canvas.drawnState = () => this.drawnState();
    this.history = new FrameHistory(8000);  // the frames held, for the scrubber
    this.scrubbed = null;                     // the frame shown by the scrubber, null: the newest
    this.scrubber = h("input", { type: "range", class: "scrubber", "data-scrub": "", min: 0, max: 0, step: 0.01, value: 0, disabled: true,
                                 "aria-label": "simulated time shown (a paused or ended run)", oninput: () => this.scrubTo(Number(this.scrubber.value)) });
    this.scrubLabel = h("span", { class: "scrub-time" }, "");
    const key = (cls, label) => h("span", { class: `key ${cls}` }, h("i", {}), label);
    const legend = h("p", { class: "figure-legend", "data-figure-legend": "" },
      key("leg0", "leg 0"), key("leg1", "leg 1"), key("torso", "torso"), key("cm", "whole-body CM"),
      key("grf", "ground reaction force (at the stance foot)"), key("slip", "a sliding foot (finite friction)"));
    const scrubRow = h("div", { class: "scrub-row" }, h("label", {}, "review: ", this.scrubber), this.scrubLabel);
    const plotHost = h("div", { class: "plots" });
    this.steer = new SteerPanel(app.params, (key, value) => this.setParam(key, value));
    this.pushControl = new PushControl((fx, fz, duration) => this.push(fx, fz, duration), this.canvas,
      () => this.run != null && !this.element.hasAttribute("data-read-only") &&
            ["RUN_STATUS_RUNNING", "RUN_STATUS_PAUSED"].includes(this.run.status));
    this.steer.element.prepend(this.pushControl.element);
    this.steps = new StepTable(app.stepMetrics);
    this.element = h("section", { class: "pane", id: `pane-${name}`, "data-pane": name },
      h("header", { class: "pane-head" },
        h("h2", {}, name === "a" ? "Run" : "Compared run"),
        app.onClose ? h("button", { type: "button", class: "close", "aria-label": "close this pane", onclick: app.onClose }, "×") : null),
      this.statusList,
      this.origin,
      h("div", { class: "controls" },
        h("span", { class: "run-controls" },
          this.pauseToggle = button("Pause", "pause", { class: "pause-toggle" }),
          h("span", { class: "step" }, button("Step", "step"), this.stepTicks, h("span", { class: "unit" }, "ms")),
          button("Reset", "reset"), button("Stop", "stop")),
        h("span", { class: "downloads" }, "download: ", this.csvLink, " ", this.summaryLink)),
      this.message,
      this.pastNote,
      this.canvas,
      legend,
      scrubRow,
      h("div", { class: "pane-body" }, plotHost, this.steps.element, this.steer.element));
    this.plots = new RunPlots(plotHost);
    for (const link of [this.csvLink, this.summaryLink]) guardDownload(link, (text) => this.say(text));
    // the pointer over a time plot shows the runner at that time, once the run is not going on
    this.plots.onCursor = (t) => { if (t != null && this.reviewable()) this.scrubTo(t); };
  }

  /**
   * Shows `runId`: subscribes to its stream from the past the plots show, and drops the previous
   * subscription. The run shown already (a reconnect, opened again) is taken up where its stream
   * stopped; `replay` has the server replay the past again, and the plots and the table show
   * what they hold until all of it is in, then only the replay.
   */
  async open(runId, { replay = false } = {}) {
    const connection = this.app.connection;
    const ticket = ++this.opening;
    this.unsubscribe();
    this.endPast();
    if (this.runId !== runId) {
      this.forget();
      this.run = null;
      this.refusedAsDemo = false;
      this.steer.clearNotes();
    }
    let takeUp = this.runId === runId && !replay ? this.newest?.simTime : undefined;
    this.runId = runId;
    this.element.dataset.runId = runId;
    delete this.element.dataset.deleted;
    this.plots.runLabel = runId;
    // the links carry the access token, if any (a download cannot send a header)
    this.csvLink.href = withToken(`/runs/${encodeURIComponent(runId)}/trajectory.csv`);
    this.summaryLink.href = withToken(`/runs/${encodeURIComponent(runId)}/summary.json`);
    this.csvLink.setAttribute("download", `${runId}-trajectory.csv`);
    this.summaryLink.setAttribute("download", `${runId}-summary.json`);
    if (!replay) this.say("");
    const run = (await connection.request("getRun", { runId })).run;
    if (ticket !== this.opening) return null;
    const simTime = run.simTime ?? 0;
    if (takeUp !== undefined && simTime + 1e-9 < takeUp) {
      // run ids start again at r1 when the server restarts: the same id, earlier in time and not
      // reset by anyone, is another run
      this.forget();
      this.steer.clearNotes();
      this.say(`The server restarted: ${runId} is a new run now (it was at t = ${takeUp.toFixed(1)} s).`, "info");
      takeUp = undefined;
    } else if (takeUp !== undefined && simTime - PAST_S > takeUp) {
      this.forget();  // away longer than the plots show: start them again from the run's past
      takeUp = undefined;
    }
    const ended = ENDED.includes(run.status);
    // an ended run is reviewed whole (every step in the table); a going one from what the plots show
    const from = takeUp !== undefined ? takeUp + this.tickS : ended ? 0 : Math.max(0, simTime - PAST_S);
    // an ended run streams nothing live: its past on a grid of 10 ms of simulated time whatever
    // its pace (the rate is per second of wall time at the run's pace)
    const pace = run.pacing === "PACING_MULTIPLE" ? (run.speed || 1) : 1;
    const rate = ended ? Math.min(FRAME_RATE_HZ * pace, this.app.maxRateHz || 1000) : FRAME_RATE_HZ;
    // the plots take the run's current settings as those of its past, unless taken up
    if (takeUp === undefined) this.setRun(run);
    this.missed = 0;
    this.held = replay ? [] : null;
    this.beginPast(from, takeUp === undefined);
    let reply;
    try {
      reply = await connection.request("subscribe", { runId, maxRateHz: rate, fromSimTime: from });
    } catch (error) {
      if (ticket !== this.opening) return null;
      this.held = null;
      this.endPast();
      if (error.code === "out_of_range" && error.field === "subscribe.fromSimTime") {
        // too long a run for the server to replay: from now on
        reply = await connection.request("subscribe", { runId, maxRateHz: rate });
        this.element.dataset.history = "refused";
        this.say(`The server does not replay this run's past (${error.message}): the plots start now.`, "info");
      } else if (error.code === "invalid_state" && run.recorded) {
        return this.showRecording(run, ticket);
      } else {
        throw error;
      }
    }
    if (ticket !== this.opening) {
      connection.request("unsubscribe", { subscriptionId: reply.subscriptionId }).catch(() => {});
      return null;
    }
    this.subscriptionId = reply.subscriptionId;
    if (reply.frameIntervalS) this.plots.frameInterval = reply.frameIntervalS;
    this.setRun(reply.run);
    if (!this.catchingUp && !this.newest) {
      // no past streamed: the last step the run reports stands for it
      if (reply.run.lastStep && this.plots.eri.length === 0) this.plots.addTouchdown(reply.run.lastStep, null);
      this.steps.add(reply.run.lastStep);
    }
    return reply;
  }

  unsubscribe() {
    if (!this.subscriptionId) return;
    const old = this.subscriptionId;
    this.subscriptionId = null;
    this.app.connection.request("unsubscribe", { subscriptionId: old }).catch(() => {});
  }

  /** Clears what the pane shows of a run: plots, steps, the runner. */
  forget() {
    this.values.clear();
    this.plots.reset();
    this.steps.reset();
    this.frame = null;
    this.newest = null;
    this.history.clear();
    this.scrubbed = null;
    this.frameDirty = true;
    delete this.canvas.dataset.drawn;
  }

  // the past streams in from `from` (s) until EVENT_TYPE_HISTORY_END; `assumed`: the plots
  // hold the run's current settings, not those it had then
  beginPast(from, assumed) {
    this.catchingUp = true;
    this.pastFrom = from;
    if (!this.held) this.plots.beginPast(from, assumed);  // a replay in place: when it is all in
    this.element.dataset.history = "loading";
    this.pastNote.textContent = `Loading the past of ${this.runId} from t = ${from.toFixed(1)} s…`;
    this.pastNote.hidden = false;
  }

  endPast() {
    this.pastNote.hidden = true;
    if (!this.catchingUp) return;
    const held = this.held;
    this.held = null;
    if (held) {
      // the replay in place of what was shown, in one go
      this.plots.replayPast(this.pastFrom);
      this.steps.reset();
      this.newest = null;
      this.history.clear();
      for (const m of held) if (m.frame) this.onFrame(m.frame); else this.onEvent(m.event);
    }
    this.catchingUp = false;
    this.plots.endPast();
    this.element.dataset.history = "joined";
    // the runner as it is now, not animated through its past
    if (this.newest) this.frame = this.newest;
    this.frameDirty = true;
  }

  /** A full RunInfo replaces what is shown; an event's `partial` update merges into it. */
  setRun(run, partial = false) {
    const was = this.run?.status;
    this.run = partial ? { ...this.run, ...run } : { ...run };
    // a fall learnt from the run's state rather than its event (the server sends no event for
    // some falls) is said as the event would say it
    if (this.run.status === "RUN_STATUS_FALLEN" && was && was !== "RUN_STATUS_FALLEN" && this.fallSaid !== this.runId && !partial) {
      this.fallSaid = this.runId;
      this.say(`The runner fell at t = ${fixed(this.run.simTime, 3)} s: ${this.run.outcome || "?"}.`, "info");
    }
    if (run.params) {
      // the ground comes with the parameters (proto3 JSON leaves an empty profile out: flat)
      this.figure.setTerrain(run.terrain || []);
      for (const p of run.params) this.values.set(p.key, p.text ?? p.number ?? 0);
      this.steer.setValues(run.params);
      // while the past streams in, its changes set the plots' (they end at the current values)
      const target = run.params.find((p) => p.key === "target_speed");
      if (target && !this.catchingUp) this.plots.setTargetSpeed(target.number ?? 0);
      const controller = run.params.find((p) => p.key === "controller");
      if (controller && !this.catchingUp) this.plots.setRegulated(controller.text === "regulated");
    }
    this.showStatus();
  }

  showStatus() {
    const run = this.run || {};
    this.statusFields ??= new Map([...this.statusList.querySelectorAll("[data-field]")].map((e) => [e.dataset.field, e]));
    const set = (key, text) => setText(this.statusFields.get(key), text);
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
    if (this.element.dataset.status !== statusName(run.status)) this.element.dataset.status = statusName(run.status);
    this.showActions(run);
    this.showOrigin(run);
  }

  /** One Pause/Resume button; actions the run's status does not allow are greyed out. */
  showActions(run) {
    const allowed = applicableActions(run.status);
    const paused = run.status === "RUN_STATUS_PAUSED";
    if (this.pauseToggle.dataset.action !== (paused ? "resume" : "pause")) this.pauseToggle.dataset.action = paused ? "resume" : "pause";
    setText(this.pauseToggle, paused ? "Resume" : "Pause");
    this.actionButtons ??= [...this.element.querySelectorAll(".run-controls button[data-action]")];
    for (const button of this.actionButtons) setProperty(button, "disabled", !allowed.has(button.dataset.action));
    setProperty(this.stepTicks, "disabled", !allowed.has("step"));
  }

  /** The demo (read-only, with the fork offered) or the run a fork was copied from. */
  showOrigin(run) {
    const readOnly = run.demo === true || this.refusedAsDemo;
    if (this.element.hasAttribute("data-read-only") !== readOnly) this.element.toggleAttribute("data-read-only", readOnly);
    setProperty(this.forkButton, "hidden", !readOnly);
    if (readOnly) {
      setText(this.originText, run.demo === true
        ? `${run.runId} is the server's demo run: anyone may watch it, only its operator may steer it.`
        : `${run.runId ?? this.runId} may only be watched from here.`);
    } else if (run.forkedFrom) {
      setText(this.originText, `fork of ${run.forkedFrom} at ${fixed(run.forkedAtSimTime ?? 0, 1)} s`);
    } else {
      setText(this.originText, "");
    }
    setProperty(this.origin, "hidden", this.originText.textContent === "");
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
    if (action === "step") body.steps = Math.max(1, Math.min(this.maxStepTicks, Math.round(Number(this.stepTicks.value) || 1)));
    try {
      const reply = await this.app.connection.request("controlRun", body);
      this.setRun(reply.run);
      this.say("");
    } catch (error) {
      if (error.code === "forbidden") this.refusedSteering(action, error);
      else this.say(`${action} refused: ${error.message}${error.code ? ` (${error.code})` : ""}`);
    }
  }

  async push(fx, fz, duration) {
    try {
      return await this.app.connection.request("push", { runId: this.runId, forceX: fx, forceZ: fz, durationS: duration });
    } catch (error) {
      if (error.code === "forbidden") this.refusedSteering("the push", error);
      throw error;
    }
  }

  async setParam(key, value) {
    const param = this.labels.get(key);
    // infinity (a range open above, as friction's "inf": no slip) goes as text: JSON has no number for it
    const infinite = value === Infinity && Number(param?.max) === Infinity;
    const entry = param?.isChoice || infinite ? { key, text: infinite ? "inf" : String(value) } : { key, number: value };
    if (!param?.isChoice && !infinite && !Number.isFinite(value)) {
      throw new Error(`${key}: enter a number${Number(param?.max) === Infinity ? " or inf" : ""}`);
    }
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
    if (this.held) { this.held.push({ frame }); return; }
    // a state already plotted (the past and the live stream overlap by a frame) is not a new point
    if (this.newest && frame.simTime <= this.newest.simTime) return;
    this.newest = frame;
    this.missed = Math.max(this.missed, frame.missed ?? 0);
    this.plots.addFrame(frame);
    this.history.push(frame);
    if (this.catchingUp) return;  // the past is plotted, not drawn at full speed
    this.frame = frame;
    this.frameDirty = true;
  }

  onEvent(event) {
    event.simTime ??= 0;
    if (this.held && event.type !== "EVENT_TYPE_HISTORY_END" && event.type !== "EVENT_TYPE_DELETED") {
      this.held.push({ event });
      return;
    }
    this.missed = Math.max(this.missed, event.missed ?? 0);
    switch (event.type) {
      case "EVENT_TYPE_TOUCHDOWN": {
        // CM x at the touchdown, from the newest frame carried forward at its velocity
        const f = this.newest;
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
        this.plots.addMark(event.simTime, `${SHORT_NAMES[event.key] || event.key} = ${shown}`);
        this.steer.setValues([{ key: event.key, value: shown }]);
        this.values.set(event.key, shown);
        this.showStatus();
        if (event.key === "target_speed") this.plots.setTargetSpeed(value, event.simTime);
        if (event.key === "controller") this.plots.setRegulated(shown === "regulated", event.simTime);
        break;
      }
      case "EVENT_TYPE_HISTORY_END":
        this.endPast();
        break;
      case "EVENT_TYPE_RESET":
        this.fallSaid = null;
        this.plots.reset();
        this.history.clear();
        this.scrubbed = null;
        this.steps.reset();
        this.frame = null;
        this.newest = null;
        this.setRun({ status: "RUN_STATUS_RUNNING", simTime: 0, outcome: "" }, true);
        this.refresh();
        break;
      case "EVENT_TYPE_PAUSED": this.setRun({ status: "RUN_STATUS_PAUSED" }, true); break;
      case "EVENT_TYPE_RESUMED": this.setRun({ status: "RUN_STATUS_RUNNING" }, true); this.endScrub(); break;
      case "EVENT_TYPE_FINISHED":
        this.setRun({ status: "RUN_STATUS_FINISHED" }, true);
        this.replayMissed();
        break;
      case "EVENT_TYPE_STOPPED":
        this.setRun({ status: "RUN_STATUS_STOPPED", outcome: event.reason || "" }, true);
        this.replayMissed();
        break;
      case "EVENT_TYPE_PUSH_RECOVERED":
        if (!this.catchingUp) this.say(`Back to its speed before the push ${event.value ?? 0} steps after it.`, "info");
        break;
      case "EVENT_TYPE_FALL":
        this.setRun({ status: "RUN_STATUS_FALLEN", outcome: event.reason || "" }, true);
        this.fallSaid = this.runId;
        this.say(`The runner fell at t = ${fixed(event.simTime, 3)} s: ${event.reason}.`, "info");
        this.replayMissed();
        break;
      case "EVENT_TYPE_DELETED":
        this.subscriptionId = null;
        this.endPast();
        this.element.dataset.deleted = "";
        this.setRun({ status: "RUN_STATUS_UNSPECIFIED" }, true);
        this.say(`Run ${this.runId} was deleted on the server.`, "info");
        break;
      default:
        break;
    }
  }

  /**
   * A run faster than the connection loses frames and events live (newest wins). Once it has
   * ended, the server replays its past to the pane, every frame of the grid and every step.
   */
  async replayMissed() {
    if (!this.missed) return;
    const missed = this.missed;
    try {
      if (!(await this.open(this.runId, { replay: true }))) return;
    } catch (error) {
      if (error.code !== "disconnected") this.say(`${this.runId}: ${error.message}`);
      return;
    }
    // nothing said: the plots are simply whole again, and the pane's own message (a fall) stays
    this.element.dataset.replayed = String(missed);
  }

  /**
   * A run the server keeps only as its recording (made by an earlier server) cannot be
   * subscribed to: its plots of frames are drawn from its trajectory download (the last
   * PAST_S of it, on the stream's grid; not for a run so long that the download is hundreds
   * of megabytes), its step table holds the last step it reports.
   */
  async showRecording(run, ticket) {
    this.element.dataset.history = "recording";
    this.forget();  // opened again (a reconnect): drawn again from the download
    this.setRun(run);
    this.steps.add(run.lastStep);
    if (run.lastStep) this.plots.addTouchdown(run.lastStep, null);
    const long = (run.simTime ?? 0) > RECORDING_MAX_S;
    this.say(`${run.runId} is kept only as a recording by the server: nothing streams${long ? "" : "; its plots are drawn from its trajectory download"}.`, "info");
    if (long) return null;
    const from = Math.max(0, (run.simTime ?? 0) - PAST_S);
    const response = await fetch(this.csvLink.href).catch(() => null);
    if (!response?.ok || ticket !== this.opening) return null;
    const [header, ...rows] = (await response.text()).trim().split("\n");
    if (ticket !== this.opening) return null;
    const col = Object.fromEntries(header.split(",").map((name, i) => [name, i]));
    const every = Math.round(1 / (FRAME_RATE_HZ * this.tickS));
    rows.forEach((line, i) => {
      const v = line.split(",");
      const num = (name) => Number(v[col[name]]);
      const t = num("t");
      if (t < from - 1e-9 || (Math.round(t / this.tickS) % every && i !== rows.length - 1)) return;
      this.onFrame(frameOfRow(num, v[col.phase] === "stance", t / (every * this.tickS), "knee_x_0" in col));
    });
    if (this.frame) this.frame.steps = run.stepCount ?? 0;
    return null;
  }

  /** Re-reads the run's state (status, mean speed, params) from the server. */
  async refresh() {
    if (!this.runId || "deleted" in this.element.dataset) return;
    try {
      const reply = await this.app.connection.request("getRun", { runId: this.runId });
      this.setRun(reply.run);
    } catch (error) {
      if (error.code !== "disconnected") this.say(`${this.runId}: ${error.message}`);
    }
  }

  /** A run not going on (paused or ended) may be reviewed: scrubbed, or followed by the plots' cursor. */
  reviewable() {
    return !this.catchingUp && this.history.frames.length > 0 && (this.run?.status !== "RUN_STATUS_RUNNING" || this.plots.frozenAt != null);
  }

  /** Draws the runner as it was at simulated time `t` (the frame held nearest to it). */
  scrubTo(t) {
    const frame = this.history.at(t);
    if (!frame) return;
    this.scrubbed = frame;
    this.scrubber.value = String(frame.simTime);
    this.scrubLabel.textContent = `t = ${frame.simTime.toFixed(2)} s`;
    this.plots.setCursorTime(frame.simTime);
    this.frameDirty = true;
  }

  /** Back to the newest frame. */
  endScrub() {
    this.scrubbed = null;
    this.plots.setCursorTime(null);
    this.frameDirty = true;
  }

  showScrubRange() {
    const first = this.history.first, last = this.history.last;
    setProperty(this.scrubber, "min", String(first?.simTime ?? 0));
    setProperty(this.scrubber, "max", String(last?.simTime ?? 0));
    setProperty(this.scrubber, "value", String(last?.simTime ?? 0));
    setText(this.scrubLabel, last ? `t = ${last.simTime.toFixed(2)} s` : "");
  }

  /** What was drawn last (read by the tests). */
  drawnState() {
    const d = this.figure.drawn, frame = this.scrubbed ?? this.frame;
    if (!d || !frame) return null;
    return { simTime: d.simTime, seq: d.seq, cm: d.cm, cmPx: d.cmPx, grfPx: d.grfPx, scale: d.scale, groundY: d.groundY,
             slipPx: d.slipPx, cameraZ: d.cameraZ, terrainVertices: d.terrainVertices, groundPx: d.groundPx, kneesPx: d.kneesPx,
             knees: frame.knee ?? null, steps: frame.steps ?? 0, eriPoints: this.plots.eri.length, scrubbed: Boolean(this.scrubbed) };
  }

  /** Called from requestAnimationFrame. */
  render() {
    const reviewable = this.reviewable();
    if (reviewable !== !this.scrubber.disabled) {
      this.scrubber.disabled = !reviewable;  // the slider's range is kept only while it is usable
      if (reviewable && !this.scrubbed) this.showScrubRange();
      // a run going on is not under review: no time of an earlier run left beside the slider
      if (!reviewable) setText(this.scrubLabel, "");
    }
    if (this.frameDirty) {
      this.frameDirty = false;
      const frame = this.scrubbed ?? this.frame;
      this.figure.draw(frame);
      const d = frame && this.figure.drawn;
      // the attribute changes with each frame drawn (its simulated time); the rest on request
      if (d) this.canvas.dataset.drawn = String(d.simTime);
      if (this.element.dataset.missed !== String(this.missed)) this.element.dataset.missed = String(this.missed);
      this.readoutsDirty = true;
    }
    // the readouts (time, steps, the scrubber's range) at most 10 times a second: text that
    // changes at every animation frame would repaint the page around it at every frame
    const now = performance.now();
    if (this.readoutsDirty && now - (this.readoutsAt ?? 0) >= READOUT_INTERVAL_MS) {
      this.readoutsDirty = false;
      this.readoutsAt = now;
      if (!this.scrubbed && !this.scrubber.disabled) this.showScrubRange();
      this.showStatus();
    }
    this.plots.render();
    this.steps.render();
  }
}

/** The frames a pane holds, in simulated time: a buffer compacted when it fills. */
class FrameHistory {
  constructor(cap) { this.frames = []; this.cap = cap; }
  push(frame) {
    this.frames.push(frame);
    if (this.frames.length > 2 * this.cap) { this.frames.copyWithin(0, this.frames.length - this.cap); this.frames.length = this.cap; }
  }
  clear() { this.frames.length = 0; }
  get first() { return this.frames[0]; }
  get last() { return this.frames[this.frames.length - 1]; }
  /** The frame nearest simulated time `t`. */
  at(t) {
    const f = this.frames;
    let lo = 0, hi = f.length - 1;
    if (hi < 0) return null;
    while (lo < hi) { const mid = (lo + hi) >> 1; if (f[mid].simTime < t) lo = mid + 1; else hi = mid; }
    return lo > 0 && Math.abs(f[lo - 1].simTime - t) < Math.abs(f[lo].simTime - t) ? f[lo - 1] : f[lo];
  }
}

/**
 * A frame as the stream has it, from a row of the trajectory CSV (`num` reads a column); with
 * the knees when the CSV has their columns (a model with knees).
 */
function frameOfRow(num, stance, seq, knees) {
  const hip = { x: num("hip_x"), z: num("hip_z") };
  const legAngle = [num("angle_0"), num("angle_1")], legLength = [num("length_0"), num("length_1")];
  const leg = stance ? num("stance_leg") : -1;
  const foot = stance ? { x: hip.x + legLength[leg] * Math.sin(legAngle[leg]), z: hip.z - legLength[leg] * Math.cos(legAngle[leg]) } : {};
  return { simTime: num("t"), seq: Math.ceil(seq - 1e-9), cm: { x: num("x"), z: num("z") }, cmVelocity: { x: num("vx"), z: num("vz") },
           pitch: num("pitch"), phase: stance ? "PHASE_STANCE" : "PHASE_FLIGHT", stanceLeg: leg, hip, legAngle, legLength,
           grf: { x: num("grf_x"), z: num("grf_z") }, stanceFoot: foot, eri: num("eri"),
           ...(knees ? { knee: [{ x: num("knee_x_0"), z: num("knee_z_0") }, { x: num("knee_x_1"), z: num("knee_z_1") }] } : {}) };
}
