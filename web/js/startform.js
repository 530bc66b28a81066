// The form that starts a run: a scenario, the controller (up front, set to the demo run's until
// the user picks another), any parameter (built from the server's list with its unit and range;
// only the values the user changes are sent, so the scenario keeps its own), and the pacing.
// The run a new one replaces in its pane is stopped unless the user keeps it. A refused request
// shows the server's message by the offending field, until that field is edited.
import { h, rangeText } from "./dom.js";

export class StartForm {
  /** @param {object} hello the server's hello reply; @param {(request, target) => Promise} create */
  constructor(hello, create) {
    this.create = create;
    this.fields = new Map();
    this.scenario = h("select", { name: "scenario", "aria-label": "scenario" },
      hello.scenarios.map((s) => h("option", { value: s.name, title: s.description }, s.name)));
    this.scenarioNote = h("p", { class: "hint" });
    const describe = () => {
      const s = hello.scenarios.find((x) => x.name === this.scenario.value);
      this.scenarioNote.textContent = s ? scenarioNote(s, hello.params) : "";
    };
    this.scenario.addEventListener("change", describe);
    describe();
    this.pacing = h("select", { name: "pacing", "aria-label": "pacing" },
      h("option", { value: "PACING_REALTIME" }, "real time"),
      h("option", { value: "PACING_MULTIPLE" }, "× real time"),
      h("option", { value: "PACING_AS_FAST_AS_POSSIBLE" }, "as fast as possible"));
    this.speed = h("input", { type: "number", name: "speed", value: 2, min: 0, max: hello.limits?.maxSpeed ?? 1000, step: "any", "aria-label": "speed multiple", disabled: true });
    this.pacing.addEventListener("change", () => { this.speed.disabled = this.pacing.value !== "PACING_MULTIPLE"; });
    this.startPaused = h("input", { type: "checkbox", name: "startPaused" });
    this.keepPrevious = h("input", { type: "checkbox", name: "keepPrevious" });
    this.target = h("select", { name: "target", "aria-label": "open the new run in" },
      h("option", { value: "a" }, "the main pane"), h("option", { value: "b" }, "the compare pane"));
    this.status = h("p", { class: "form-status", role: "alert" });

    const controller = hello.params.find((p) => p.key === "controller");
    const others = hello.params.filter((p) => p !== controller);
    const live = others.filter((p) => p.live), fixedOnes = others.filter((p) => !p.live);
    this.element = h("form", { class: "start-form", id: "start-form", onsubmit: (e) => { e.preventDefault(); this.submit(); } },
      h("h2", {}, "Start a run"),
      h("label", { class: "row" }, "scenario", this.scenario), this.scenarioNote,
      controller ? h("div", { class: "controller-row" }, this.field(controller)) : null,
      h("div", { class: "row" }, h("label", {}, "pacing ", this.pacing), h("label", {}, "× ", this.speed)),
      h("label", { class: "row check" }, this.startPaused, "start paused"),
      h("details", { class: "params" }, h("summary", {}, `Parameters (${others.length}; blank = the scenario's value)`),
        h("h3", {}, "can change while running"), live.map((p) => this.field(p)),
        h("h3", {}, "fixed once the run starts"), fixedOnes.map((p) => this.field(p))),
      h("label", { class: "row" }, "open in ", this.target),
      h("label", { class: "row check" }, this.keepPrevious, "keep the previous run going",
        h("span", { class: "hint" }, "otherwise the run this one replaces in its pane is stopped")),
      h("button", { type: "submit", class: "primary" }, "Start run"),
      this.status);
  }

  field(param) {
    const input = param.isChoice
      ? h("select", { name: param.key, "aria-label": param.key },
          h("option", { value: "" }, `(scenario's; default ${param.defaultValue})`),
          (param.choices || []).map((c) => h("option", { value: c }, c)))
      : h("input", { type: "text", inputmode: "decimal", name: param.key, placeholder: param.defaultValue, "aria-label": param.key, autocomplete: "off" });
    const note = h("span", { class: "field-note" });
    const row = h("div", { class: "param-row", dataset: { key: param.key }, title: param.description },
      h("label", {}, h("code", {}, param.key), h("span", { class: "range" }, rangeText(param))),
      input, h("span", { class: "unit" }, param.unit && param.unit !== "1" ? param.unit : ""),
      h("small", { class: "description" }, param.description), note);
    if (param.key === "controller") input.addEventListener("change", () => { this.controllerChosen = true; });
    // an edited field is no longer the one refused
    input.addEventListener(param.isChoice ? "change" : "input", () => { note.textContent = ""; row.classList.remove("refused"); });
    this.fields.set(param.key, { param, input, note, row });
    return row;
  }

  /** Picks the controller the demo run uses, unless the user has chosen one. */
  setDefaultController(value) {
    const entry = this.fields.get("controller");
    if (!entry || this.controllerChosen || !(entry.param.choices || []).includes(value)) return;
    entry.input.value = value;
    entry.row.dataset.default = "demo";
  }

  /** The createRun request the form describes, and the parameter keys in the order sent. */
  request() {
    const params = [];
    for (const { param, input } of this.fields.values()) {
      const raw = input.value.trim();
      if (raw === "") continue;
      // "inf" for a range open above (friction: no slip) goes as text, as JSON has no infinity
      if (param.isChoice || (Number(param.max) === Infinity && /^\+?inf(inity)?$/i.test(raw))) params.push({ key: param.key, text: raw });
      else params.push({ key: param.key, number: Number(raw) });
    }
    const body = { scenario: this.scenario.value, params, pacing: this.pacing.value };
    if (this.pacing.value === "PACING_MULTIPLE") body.speed = Number(this.speed.value);
    if (this.startPaused.checked) body.startPaused = true;
    return body;
  }

  async submit() {
    for (const { note, row } of this.fields.values()) { note.textContent = ""; row.classList.remove("refused"); }
    const body = this.request();
    const bad = body.params.find((p) => "number" in p && !Number.isFinite(p.number));
    if (bad) { this.showFieldError(bad.key, `${bad.key}: not a number`); return; }
    this.status.textContent = "starting…";
    this.status.className = "form-status";
    try {
      const run = await this.create(body, this.target.value, { keepPrevious: this.keepPrevious.checked });
      this.status.textContent = `started ${run.runId} (${run.scenario})`;
      this.status.className = "form-status ok";
    } catch (error) {
      // "createRun.params[2].number" names the third parameter sent; a bare key names itself
      const index = /params\[(\d+)\]/.exec(error.field || "");
      const key = index ? body.params[Number(index[1])]?.key : error.field;
      if (key && this.fields.has(key)) this.showFieldError(key, error.message);
      this.status.textContent = `refused: ${error.message}`;
      this.status.className = "form-status error";
    }
  }

  showFieldError(key, message) {
    const entry = this.fields.get(key);
    entry.row.classList.add("refused");
    entry.note.textContent = message;
    const details = entry.row.closest("details");
    if (details) details.open = true;
  }
}

/** The scenario's description and its length, said once; a study scenario says what is run of it. */
function scenarioNote(scenario, params) {
  const length = scenario.durationS ? `${scenario.durationS} s` : "open-ended";
  const said = scenario.durationS && new RegExp(`\\b${scenario.durationS} s\\b`).test(scenario.description);
  let note = said ? scenario.description : `${scenario.description} (${length})`;
  if (scenario.name === "robustness") {
    const r = params.find((p) => p.key === "stance_force");
    note += `. A study of five R values, of which the viewer runs one: the study's base configuration` +
      ` (R = ${r?.defaultValue ?? "the scenario's"} N), the very run steady is. Set stance_force under Parameters to run another of them.`;
  }
  return note;
}
