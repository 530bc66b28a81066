// The gait-analysis pane: the periodic gait of a configuration (an orbit: the stride map's fixed
// point at the flight apex and its Floquet multipliers), or that gait followed as one parameter
// changes (a continuation, with the bifurcations located between its nodes), computed by the
// server with progress and cancel (docs/protocol.md, "analyze"; docs/stability.md).
// It draws the multipliers in the complex plane with the unit circle; the branch (speed and
// max |multiplier| against the parameter, |m| = 1 and the bifurcations marked); and the return
// map of the apex forward speed: the warm-up run's apexes step to step (the orbit's
// `warmupApexSpeeds`, the transient that approaches the orbit) and the fixed point on the
// diagonal. A refused request shows the server's message by the field it names.
import uPlot from "../vendor/uPlot.esm.js";
import { h, rangeText, fixed } from "./dom.js";

const KINDS = { orbit: "ANALYSIS_KIND_ORBIT", continuation: "ANALYSIS_KIND_CONTINUATION" };
const BIFURCATION_NAMES = { period_doubling: "period doubling", fold: "fold", neimark_sacker: "Neimark–Sacker" };
// keys the gait does not depend on (they set only a run's start or length): not offered to follow
const NOT_FOLLOWED = new Set(["duration", "initial_speed", "initial_height"]);

const num = (v) => (typeof v === "number" ? v : Number(v ?? 0));
const value = (digits, unit = "") => (u, v) => (v == null || Number.isNaN(v) ? "–" : `${v.toFixed(digits)}${unit}`);

/** Vertical dashed lines at the bifurcations' parameter values, labelled with their kind. */
function bifurcationPlugin(getMarks) {
  return {
    hooks: {
      draw: [(u) => {
        const ctx = u.ctx, { top, height } = u.bbox;
        ctx.save();
        ctx.font = `${Math.round(10 * devicePixelRatio)}px system-ui, sans-serif`;
        ctx.strokeStyle = "#9b2c8f"; ctx.fillStyle = "#9b2c8f";
        ctx.lineWidth = devicePixelRatio;
        ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
        getMarks().forEach((mark, i) => {
          if (!(mark.value >= u.scales.x.min && mark.value <= u.scales.x.max)) return;
          const x = Math.round(u.valToPos(mark.value, "x", true));
          ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
          ctx.fillText(mark.label, x + 3 * devicePixelRatio, top + (12 + 12 * (i % 3)) * devicePixelRatio);
        });
        ctx.restore();
      }],
    },
  };
}

/** [lo, hi] around the values with a margin, or [lo, hi] = fallback when there are none. */
function around(values, fallback, minSpan = 0) {
  const finite = values.filter(Number.isFinite);
  if (!finite.length) return fallback;
  let lo = Math.min(...finite), hi = Math.max(...finite);
  const pad = Math.max(minSpan - (hi - lo), 0) / 2 + 0.08 * (hi - lo);
  return [lo - pad, hi + pad];
}

export class AnalysisPane {
  /** @param {object} hello the server's hello reply; @param {Connection} connection */
  constructor(hello, connection) {
    this.connection = connection;
    this.params = hello.params || [];
    this.current = null;  // the analysis shown: {id, kind, total, done, orbits, ...}
    this.early = [];      // stream messages that came before the analysisStarted reply was read
    this.fields = new Map();  // form field name -> {input, note, row}
    this.extra = new Map();   // parameter key -> {param, input, note, row}

    const controllerParam = this.params.find((p) => p.key === "controller");
    const controllers = controllerParam?.choices?.length ? controllerParam.choices : ["paper", "regulated"];
    const scenario = h("select", { name: "scenario", id: "an-scenario" },
      (hello.scenarios || []).map((s) => h("option", { value: s.name, title: s.description }, s.name)));
    const controller = h("select", { name: "controller", id: "an-controller" },
      controllers.map((c) => h("option", { value: c, selected: c === "regulated" }, c)),
      h("option", { value: "" }, "(the scenario's)"));
    const kind = h("select", { name: "kind", id: "an-kind" },
      h("option", { value: "orbit" }, "orbit (the periodic gait)"),
      h("option", { value: "continuation" }, "continuation (over a parameter)"));
    const followed = this.params.filter((p) => !p.isChoice && !NOT_FOLLOWED.has(p.key));
    const param = h("select", { name: "param", id: "an-param" },
      followed.map((p) => h("option", { value: p.key, title: p.description, selected: p.key === "stance_force" },
        `${p.key}${p.unit ? ` (${p.unit})` : ""}`)));
    const text = (name, attrs = {}) => h("input", { type: "text", inputmode: "decimal", name, id: `an-${name}`, autocomplete: "off", ...attrs });
    const from = text("from"), to = text("to"), steps = text("steps", { value: "8" });
    const period = text("period", { placeholder: "1" }), warmup = text("warmupSteps", { placeholder: "20" });
    this.inputs = { scenario, controller, kind, param, from, to, steps, period, warmupSteps: warmup };

    const field = (name, label, input, hint = "") => {
      const note = h("span", { class: "field-note", id: `an-${name}-note`, "aria-live": "polite" });
      input.setAttribute("aria-describedby", note.id);
      const row = h("div", { class: "an-field", dataset: { field: name } },
        h("label", { for: input.id }, label, hint ? h("span", { class: "range" }, ` ${hint}`) : null), input, note);
      this.fields.set(name, { input, note, row });
      return row;
    };
    const fillRange = () => {
      const p = followed.find((x) => x.key === param.value);
      if (!p) return;
      const d = Number(p.defaultValue);
      from.value = Number.isFinite(d) ? String(d) : "";
      to.value = Number.isFinite(d) ? String(Math.min(p.max ?? Infinity, d * 1.25)) : "";
      this.paramHint.textContent = `${rangeText(p)}: ${p.description}`;
    };
    this.paramHint = h("p", { class: "hint", id: "an-param-hint" });
    this.continuationBox = h("fieldset", { class: "an-continuation" },
      h("legend", {}, "Continuation"),
      field("param", "parameter", param), this.paramHint,
      field("from", "from", from), field("to", "to", to),
      field("steps", "steps", steps, "(intervals, 1–1000)"));
    const showKind = () => { this.continuationBox.hidden = kind.value !== "continuation"; };
    kind.addEventListener("change", showKind);
    param.addEventListener("change", fillRange);

    this.startButton = h("button", { type: "submit", class: "primary", id: "an-start" }, "Start analysis");
    this.cancelButton = h("button", { type: "button", id: "an-cancel", disabled: true, onclick: () => this.cancel() }, "Cancel");
    this.progress = h("p", { class: "an-progress", id: "an-progress", role: "status" });
    this.status = h("p", { class: "form-status", id: "an-status", role: "alert" });
    const extras = this.params.filter((p) => p.key !== "controller");
    this.form = h("form", { class: "an-form", id: "analysis-form", novalidate: true,
                            onsubmit: (e) => { e.preventDefault(); this.start(); } },
      field("scenario", "scenario", scenario),
      field("controller", "controller", controller),
      field("kind", "analysis", kind),
      this.continuationBox,
      field("period", "period", period, "(steps per period, 1–16)"),
      field("warmupSteps", "warm-up steps", warmup, "(plain-run steps before Newton)"),
      h("details", { class: "params" }, h("summary", {}, `Parameters (${extras.length}; blank = the scenario's value)`),
        extras.map((p) => this.paramRow(p))),
      h("div", { class: "an-buttons" }, this.startButton, this.cancelButton),
      this.progress, this.status);

    // results
    this.summary = h("dl", { class: "stats an-summary", id: "an-summary" });
    this.nodeSelect = h("select", { id: "an-node", name: "node", onchange: () => this.draw() });
    this.nodeRow = h("label", { class: "an-node", hidden: true }, "orbit shown: ", this.nodeSelect);
    this.bifurcations = h("ul", { class: "an-bifurcations", id: "an-bifurcations", "aria-label": "bifurcations" });
    this.bifurcationBox = h("div", { class: "an-bifurcation-box", hidden: true },
      h("h3", {}, "Bifurcations"), this.bifurcations);
    this.plotHost = h("div", { class: "plots an-plots" });
    this.results = h("div", { class: "an-results", id: "an-results", hidden: true },
      this.nodeRow, this.summary, this.bifurcationBox, this.plotHost);

    this.element = h("div", { class: "an-body" }, this.form,
      h("div", { class: "an-output" }, this.results,
        h("p", { class: "hint an-empty", id: "an-empty" }, "No analysis yet: choose a configuration and start one.")));
    showKind();
    fillRange();
    this.makeCharts();
  }

  paramRow(param) {
    const input = param.isChoice
      ? h("select", { name: param.key, "aria-label": param.key },
          h("option", { value: "" }, `(scenario's; default ${param.defaultValue})`),
          (param.choices || []).map((c) => h("option", { value: c }, c)))
      : h("input", { type: "text", inputmode: "decimal", name: param.key, placeholder: param.defaultValue, "aria-label": param.key, autocomplete: "off" });
    const note = h("span", { class: "field-note" });
    const row = h("div", { class: "param-row", dataset: { key: param.key }, title: param.description },
      h("label", {}, h("code", {}, param.key), h("span", { class: "range" }, rangeText(param))),
      input, h("span", { class: "unit" }, param.unit || ""),
      h("small", { class: "description" }, param.description), note);
    this.extra.set(param.key, { param, input, note, row });
    return row;
  }

  // ---- the request ----------------------------------------------------------------------

  /** The analyze request the form describes, or {bad: [field, message]} for what is not a number. */
  request() {
    const i = this.inputs;
    const params = [];
    if (i.controller.value) params.push({ key: "controller", text: i.controller.value });
    for (const { param, input } of this.extra.values()) {
      const raw = input.value.trim();
      if (raw === "") continue;
      if (param.isChoice) params.push({ key: param.key, text: raw });
      else if (!Number.isFinite(Number(raw))) return { bad: [param.key, `${param.key}: not a number`] };
      else params.push({ key: param.key, number: Number(raw) });
    }
    const body = { run: { scenario: i.scenario.value, params }, kind: KINDS[i.kind.value] };
    const numbers = [["period", i.period], ["warmupSteps", i.warmupSteps]];
    if (i.kind.value === "continuation") {
      body.param = i.param.value;
      numbers.push(["from", i.from], ["to", i.to], ["steps", i.steps]);
    }
    for (const [name, input] of numbers) {
      const raw = input.value.trim();
      if (raw === "") continue;
      const v = Number(raw);
      if (!Number.isFinite(v)) return { bad: [name, `${name}: not a number`] };
      body[name] = v;
    }
    return { body };
  }

  clearErrors() {
    for (const entry of [...this.fields.values(), ...this.extra.values()]) {
      entry.row.classList.remove("refused");
      entry.note.textContent = "";
    }
  }

  /** Marks the form field an error names ("analyze.from", "analyze.run.params[1].number", ...). */
  showFieldError(name, message) {
    const entry = this.fields.get(name) || this.extra.get(name);
    if (!entry) return false;
    entry.row.classList.add("refused");
    entry.note.textContent = message;
    if (this.extra.has(name)) entry.row.closest("details").open = true;
    return true;
  }

  async start() {
    if (this.current?.running) return;
    this.clearErrors();
    const { body, bad } = this.request();
    if (bad) { this.showFieldError(...bad); this.say(`not sent: ${bad[1]}`, "error"); return; }
    this.say("starting…");
    this.progress.textContent = "";
    this.startButton.disabled = true;
    this.starting = true;
    this.early = [];
    let started;
    try {
      started = await this.connection.request("analyze", body);
    } catch (error) {
      this.starting = false;
      this.startButton.disabled = false;
      // the field as the server names it: the request's own ("analyze.from"), the run's
      // scenario, or one of the parameters sent ("analyze.run.params[2].number")
      const field = error.field || "";
      const index = /run\.params\[(\d+)\]/.exec(field);
      const name = index ? body.run.params[Number(index[1])]?.key
        : field === "analyze.run.scenario" ? "scenario" : field.replace(/^analyze\./, "");
      if (name) this.showFieldError(name, error.message);
      this.say(`refused${field ? ` (${field})` : ""}: ${error.message}`, "error", { code: error.code, field });
      return;
    }
    this.starting = false;
    const variables = started.stateVariables || [];
    const p = this.params.find((x) => x.key === body.param);
    this.current = {
      id: started.analysisId, kind: body.kind, total: started.total ?? 0, done: 0, running: true,
      orbits: [], bifurcations: [], result: null, param: body.param, unit: p?.unit || "",
      hipVx: variables.findIndex((v) => v.name === "hip_vx"), period: body.period || 1,
    };
    this.element.closest("section")?.setAttribute("data-analysis-id", this.current.id);
    this.cancelButton.disabled = false;
    this.say(`${this.current.id}: computing…`);
    this.showProgress();
    this.draw();
    for (const message of this.early.splice(0)) this.onStream(message);
  }

  async cancel() {
    const a = this.current;
    if (!a?.running) return;
    this.cancelButton.disabled = true;
    try {
      const reply = await this.connection.request("cancelAnalysis", { analysisId: a.id });
      if (a.running) this.say(`${a.id}: cancelling after ${reply.done ?? 0} / ${reply.total ?? a.total} orbits…`);
    } catch (error) {
      // unknown_analysis: it ended meanwhile; its result is on its way or here
      if (a.running) this.say(`cancel refused: ${error.message}`, "error");
    }
  }

  /** The connection changed: an analysis belongs to its connection and ends with it. */
  connectionChanged(state) {
    if (state === "connected" || !this.current?.running) return;
    this.current.running = false;
    this.finishButtons();
    this.say(`${this.current.id}: the connection was lost, and the analysis with it (the server cancels it).`, "error");
  }

  // ---- the stream -----------------------------------------------------------------------

  onStream(message) {
    const body = message.analysisProgress || message.analysisResult;
    const a = this.current;
    if (!body) return;
    if (!a || body.analysisId !== a.id) {
      if (this.starting) this.early.push(message);
      return;
    }
    if (message.analysisProgress) {
      a.done = body.done ?? a.done;
      a.total = body.total ?? a.total;
      if (body.orbit) a.orbits.push(body.orbit);
      this.showProgress();
    } else {
      a.result = body;
      a.running = false;
      a.orbits = body.orbits || [];
      a.bifurcations = body.bifurcations || [];
      this.finishButtons();
      const orbits = `${a.orbits.length} / ${a.total} orbits`;
      const wall = `${fixed(num(body.wallS), 2)} s`;
      if (body.error) this.say(`${a.id} failed: ${body.error}`, "error");
      else if (body.cancelled) this.say(`${a.id} cancelled after ${orbits} (${wall})`, "info");
      else if (body.complete) this.say(`${a.id} done: ${orbits} in ${wall}`, "ok");
      else this.say(`${a.id} stopped short: ${body.why || "no reason given"} (${orbits}, ${wall})`, "info");
      this.progress.textContent = `${a.orbits.length} / ${a.total} orbits`;
      this.progress.dataset.done = String(a.orbits.length);
    }
    this.draw();
  }

  showProgress() {
    const a = this.current;
    this.progress.textContent = `${a.done} / ${a.total} orbits${a.running ? "…" : ""}`;
    this.progress.dataset.done = String(a.done);
    this.progress.dataset.total = String(a.total);
  }

  finishButtons() {
    this.startButton.disabled = false;
    this.cancelButton.disabled = true;
  }

  say(text, kind = "", error = null) {
    this.status.textContent = text;
    this.status.className = `form-status ${kind}`;
    if (error) { this.status.dataset.code = error.code || ""; this.status.dataset.field = error.field || ""; }
    else { delete this.status.dataset.code; delete this.status.dataset.field; }
  }

  // ---- the results ----------------------------------------------------------------------

  makeCharts() {
    const chart = (name, title, opts, square = false) => {
      const box = h("figure", { class: `plot plot-${name}`, dataset: { plot: name, points: "0" }, "aria-label": title });
      this.plotHost.append(box);
      const { scales = {}, ...rest } = opts;
      const c = new uPlot({ title, width: 320, height: square ? 300 : 200, legend: { live: true },
                            cursor: { drag: { x: false, y: false } }, ...rest,
                            scales: { x: { time: false }, ...scales } },
                          [[], ...opts.series.slice(1).map(() => [])], box);
      c.box = box;
      c.square = square;
      return c;
    };
    const self = this;
    this.marks = [];
    this.planeRange = [-1.3, 1.3];
    this.mapRange = [0, 1];
    this.charts = {
      multipliers: chart("multipliers", "Floquet multipliers in the complex plane", {
        series: [{ label: "Re m", value: value(4) },
                 { label: "unit circle, Im ≥ 0", stroke: "#888", width: 1, spanGaps: true, points: { show: false }, value: value(3) },
                 { label: "unit circle, Im ≤ 0", stroke: "#888", width: 1, spanGaps: true, points: { show: false }, value: value(3) },
                 { label: "multiplier (Im m)", stroke: "#c62828", paths: () => null, points: { show: true, size: 8, fill: "#c62828" }, value: value(4) }],
        axes: [{ label: "Re m" }, { label: "Im m" }],
        scales: { x: { time: false, range: () => [...self.planeRange] }, y: { range: () => [...self.planeRange] } },
      }, true),
      branchSpeed: chart("branch-speed", "Speed along the branch", {
        series: [{ label: "parameter", value: (u, v) => (v == null ? "–" : `${v}`) },
                 { label: "speed", stroke: "#264653", width: 1.5, points: { show: true, size: 6 }, value: value(4, " m/s") }],
        axes: [{ label: "parameter" }, { label: "speed (m/s)" }],
        scales: { y: { range: (u, lo, hi) => around([lo, hi], [0, 1], 0.1) } },
        plugins: [bifurcationPlugin(() => this.marks)],
      }),
      branchMultiplier: chart("branch-multiplier", "Largest |multiplier| along the branch", {
        series: [{ label: "parameter", value: (u, v) => (v == null ? "–" : `${v}`) },
                 { label: "max |m|", stroke: "#6a4c93", width: 1.5, points: { show: true, size: 6 }, value: value(4) },
                 { label: "|m| = 1 (stability limit)", stroke: "#c62828", width: 1, dash: [6, 4], points: { show: false }, value: value(0) }],
        axes: [{ label: "parameter" }, { label: "max |multiplier|" }],
        scales: { y: { range: (u, lo, hi) => around([lo, hi, 1], [0, 1.5], 0.2) } },
        plugins: [bifurcationPlugin(() => this.marks)],
      }),
      returnMap: chart("return-map", "Return map of the apex forward speed", {
        series: [{ label: "vₖ", value: value(4, " m/s") },
                 { label: "diagonal vₖ₊₁ = vₖ", stroke: "#999", width: 1, dash: [4, 4], points: { show: false }, value: value(4, " m/s") },
                 { label: "warm-up steps", stroke: "#1f77b4", paths: () => null, points: { show: true, size: 6, fill: "#1f77b4" }, value: value(4, " m/s") },
                 { label: "fixed point", stroke: "#c62828", paths: () => null, points: { show: true, size: 11, fill: "#fff", width: 2 }, value: value(4, " m/s") }],
        axes: [{ label: "apex hip speed vₖ, step k (m/s)" }, { label: "vₖ₊₁, step k + 1 (m/s)" }],
        scales: { x: { time: false, range: () => [...self.mapRange] }, y: { range: () => [...self.mapRange] } },
      }, true),
    };
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(this.plotHost);
  }

  resize() {
    for (const c of Object.values(this.charts)) {
      if (c.box.hidden) continue;
      const width = Math.max(220, Math.floor(c.box.clientWidth));
      const height = c.square ? Math.min(width, 420) - 10 : (width < 360 ? 180 : 220);
      if (Math.abs(width - c.width) > 1 || Math.abs(height - c.height) > 1) c.setSize({ width, height });
    }
  }

  /** The orbit the multiplier plot, the summary and the return map show. */
  shownOrbit() {
    const a = this.current;
    if (!a?.orbits.length) return null;
    if (a.kind !== KINDS.continuation) return a.orbits[0];
    const k = Number(this.nodeSelect.value);
    return a.orbits[Number.isInteger(k) && k < a.orbits.length ? k : 0];
  }

  draw() {
    const a = this.current;
    document.getElementById("an-empty")?.toggleAttribute("hidden", !!a);
    this.results.hidden = !a;
    if (!a) return;
    const continuation = a.kind === KINDS.continuation;
    // the node picker: one option per node found, the choice kept while nodes come in
    const keep = this.nodeSelect.value;
    if (continuation && this.nodeSelect.options.length !== a.orbits.length) {
      this.nodeSelect.replaceChildren(...a.orbits.map((o, k) =>
        h("option", { value: String(k) }, `${a.param} = ${fixed(num(o.value), 2)}${a.unit ? ` ${a.unit}` : ""}${k === 0 ? " (first node)" : ""}`)));
      this.nodeSelect.value = keep !== "" && Number(keep) < a.orbits.length ? keep : "0";
    }
    this.nodeRow.hidden = !continuation || !a.orbits.length;
    const orbit = this.shownOrbit();
    this.drawSummary(orbit);
    this.drawMultipliers(orbit);
    this.drawReturnMap(orbit);
    this.drawBranch(continuation);
    this.resize();
  }

  drawSummary(orbit) {
    const a = this.current;
    const item = (field, label, text, title = "") => h("div", { class: "stat", title },
      h("dt", {}, label), h("dd", { dataset: { field } }, text));
    if (!orbit) {
      this.summary.replaceChildren(item("stability", "gait", a.running ? "computing…" : "no orbit found"));
      return;
    }
    const converged = !!orbit.converged;
    const multipliers = orbit.multipliers || [];
    const maxAbs = num(orbit.maxAbsMultiplier);
    const stability = !converged ? "no periodic gait found"
      : orbit.stable ? `stable: all ${multipliers.length} multipliers inside the unit circle`
      : `unstable: ${multipliers.filter((m) => num(m.abs) >= 1).length} multiplier(s) outside the unit circle`;
    const eri = (orbit.eri || []).map((e) => fixed(num(e), 4)).join(", ");
    this.summary.replaceChildren(
      item("stability", "gait", stability),
      converged ? item("maxAbs", "max |m|", fixed(maxAbs, 4)) : null,
      converged ? item("speed", "speed", `${fixed(num(orbit.speed), 4)} m/s`, "mean forward CM speed over the orbit") : null,
      converged ? item("eri", "ERI", eri || "–", "per step of the orbit") : null,
      converged ? item("strideTime", "stride time", `${fixed(num(orbit.strideTime), 4)} s`, "apex to apex over the orbit") : null,
      item("converged", "converged", converged
        ? `yes: period ${orbit.period ?? 1}, ${orbit.iterations ?? 0} Newton iterations, residual ${num(orbit.residual).toExponential(1)}`
        : `no: ${orbit.why || "no reason given"}`));
    this.summary.dataset.stable = String(converged && !!orbit.stable);
  }

  drawMultipliers(orbit) {
    const c = this.charts.multipliers;
    const ms = (orbit?.multipliers || []).map((m) => [num(m.re), num(m.im)]);
    const rows = [];
    for (let k = 0; k <= 120; k++) {
      const t = Math.PI * (1 - k / 120);
      rows.push([Math.cos(t), Math.sin(t), -Math.sin(t), null]);
    }
    for (const [re, im] of ms) rows.push([re, null, null, im]);
    rows.sort((p, q) => p[0] - q[0] || (p[3] ?? 0) - (q[3] ?? 0));
    const maxAbs = Math.max(1, ...ms.map(([re, im]) => Math.hypot(re, im)));
    this.planeRange = [-1.15 * maxAbs, 1.15 * maxAbs];
    c.setData([0, 1, 2, 3].map((i) => rows.map((r) => r[i])));
    // what the plot holds, as [re, im], for anyone checking it against the server's answer
    const held = c.data[0].map((x, i) => [x, c.data[3][i]]).filter(([, im]) => im != null);
    c.box.dataset.points = String(held.length);
    c.box.dataset.multipliers = JSON.stringify(held);
  }

  drawReturnMap(orbit) {
    const c = this.charts.returnMap;
    const a = this.current;
    const speeds = (orbit?.warmupApexSpeeds || []).map(num);
    const fixedV = orbit?.converged && a.hipVx >= 0 ? num(orbit.state?.[a.hipVx]) : null;
    const rows = [];
    for (let k = 0; k + 1 < speeds.length; k++) rows.push([speeds[k], null, speeds[k + 1], null]);
    if (fixedV != null) rows.push([fixedV, null, null, fixedV]);
    const [lo, hi] = around([...speeds, ...(fixedV != null ? [fixedV] : [])], [0, 1], 0.2);
    this.mapRange = [lo, hi];
    rows.push([lo, null, null, null], [hi, null, null, null]);
    rows.sort((p, q) => p[0] - q[0]);
    for (const r of rows) r[1] = r[0];
    c.setData([0, 1, 2, 3].map((i) => rows.map((r) => r[i])));
    c.box.dataset.points = String(Math.max(0, speeds.length - 1));
    c.box.dataset.fixedPoint = fixedV == null ? "" : String(fixedV);
    let note = c.box.querySelector(".an-note");
    if (!note) { note = h("figcaption", { class: "hint an-note" }); c.box.append(note); }
    note.textContent = !orbit ? ""
      : speeds.length ? `The ${speeds.length} apexes of the plain run that started Newton (step to step), and the fixed point's hip speed on the diagonal${a.period > 1 ? ` (the ${a.period}-step map's fixed point: the single-step map's cycle passes through it)` : ""}.`
      : "This orbit was started from the previous nodes' prediction, not a plain run: only its fixed point is drawn (the first node has the warm-up).";
  }

  drawBranch(continuation) {
    const a = this.current;
    const { branchSpeed, branchMultiplier } = this.charts;
    for (const c of [branchSpeed, branchMultiplier]) c.box.hidden = !continuation;
    this.bifurcationBox.hidden = !continuation;
    if (!continuation) return;
    const nodes = a.orbits.filter((o) => o.converged).map((o) => [num(o.value), num(o.speed), num(o.maxAbsMultiplier)])
      .sort((p, q) => p[0] - q[0]);
    const xs = nodes.map((n) => n[0]);
    const xLabel = `${a.param}${a.unit ? ` (${a.unit})` : ""}`;
    for (const c of [branchSpeed, branchMultiplier]) {
      if (c.axes[0].label !== xLabel) { c.axes[0].label = xLabel; c.series[0].label = a.param; c.redraw(true, true); }
    }
    this.marks = a.bifurcations.map((b) => ({ value: num(b.value), label: BIFURCATION_NAMES[b.kind] || b.kind }));
    branchSpeed.setData([xs, nodes.map((n) => n[1])]);
    branchMultiplier.setData([xs, nodes.map((n) => n[2]), xs.map(() => 1)]);
    for (const c of [branchSpeed, branchMultiplier]) {
      c.box.dataset.points = String(nodes.length);
      c.box.dataset.bifurcations = String(this.marks.length);
    }
    branchMultiplier.box.dataset.nodes = JSON.stringify(nodes);
    this.bifurcations.replaceChildren(...(a.bifurcations.length ? a.bifurcations.map((b) => {
      const m = (x) => `${fixed(num(x?.re), 4)}${num(x?.im) ? ` ${num(x.im) < 0 ? "−" : "+"} ${fixed(Math.abs(num(x.im)), 4)}i` : ""}`;
      return h("li", { dataset: { kind: b.kind, value: String(num(b.value)) } },
        h("strong", {}, BIFURCATION_NAMES[b.kind] || b.kind),
        ` at ${a.param} = ${fixed(num(b.value), 2)}${a.unit ? ` ${a.unit}` : ""} (in [${fixed(num(b.lo), 2)}, ${fixed(num(b.hi), 2)}]); `,
        `crossing multiplier ${m(b.inside)} (|m| ${fixed(num(b.inside?.abs), 4)}) → ${m(b.outside)} (|m| ${fixed(num(b.outside?.abs), 4)})`);
    }) : [h("li", { class: "hint" }, a.running ? "none so far" : "none between the nodes")]));
  }
}
