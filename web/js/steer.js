// Sliders and number fields for a run's live parameters, built from the server's parameter
// list: R, delta l and the regulator's target speed first, the controller gains next, the
// other live settings last. A change is sent when the slider is released or the field is
// committed; the server's acknowledgement (with the simulated time it took effect) or its
// refusal is shown next to the field.
import { h, rangeText } from "./dom.js";

const PRIMARY = ["stance_force", "leg_extension", "target_speed"];
const LABELS = { stance_force: "R", leg_extension: "Δl", target_speed: "target speed" };
const isGain = (key) => /_k[pdi]$/.test(key);

function sliderRange(param) {
  const d = Number(param.defaultValue);
  const lo = Math.max(param.min ?? 0, 0);
  let hi = param.max ?? 1;
  if (Number.isFinite(d) && d > 0) hi = Math.min(hi, 2 * d);
  // a round step (1, 0.1, 0.01, …) of at most 1/500 of the span, so typed round values stay exact
  const step = 10 ** Math.floor(Math.log10((hi - lo) / 500));
  return { lo, hi, step };
}

export class SteerPanel {
  /** @param {object[]} params the hello reply's parameter list; @param {(key, value) => Promise} send */
  constructor(params, send) {
    this.send = send;
    this.rows = new Map();
    const live = params.filter((p) => p.live);
    const group = (title, list, open) => h("details", { class: "steer-group", open },
      h("summary", {}, title), list.map((p) => this.row(p)));
    this.element = h("div", { class: "steer" },
      group("Steer", PRIMARY.map((k) => live.find((p) => p.key === k)).filter(Boolean), true),
      group("Gains", live.filter((p) => isGain(p.key)), false),
      group("Other live settings", live.filter((p) => !PRIMARY.includes(p.key) && !isGain(p.key)), false));
  }

  row(param) {
    const label = LABELS[param.key] ? `${LABELS[param.key]} (${param.key})` : param.key;
    const note = h("span", { class: "field-note", role: "status", "aria-live": "polite" });
    let input, slider = null;
    if (param.isChoice) {
      input = h("select", { name: param.key, "aria-label": label },
        (param.choices || []).map((c) => h("option", { value: c }, c)));
      input.addEventListener("change", () => this.commit(param, input.value));
    } else {
      const { lo, hi, step } = sliderRange(param);
      slider = h("input", { type: "range", name: `${param.key}-slider`, min: lo, max: hi, step, "aria-label": `${label} slider` });
      input = h("input", { type: "number", name: param.key, step: "any", "aria-label": label, inputmode: "decimal" });
      slider.addEventListener("input", () => { input.value = String(Number(slider.value)); });
      slider.addEventListener("change", () => this.commit(param, Number(slider.value)));
      input.addEventListener("change", () => this.commit(param, input.value === "" ? NaN : Number(input.value)));
    }
    const row = h("div", { class: "steer-row", dataset: { key: param.key }, title: param.description },
      h("label", {}, label, h("span", { class: "range" }, rangeText(param))),
      h("div", { class: "steer-inputs" }, slider, input, param.unit ? h("span", { class: "unit" }, param.unit) : null),
      note);
    this.rows.set(param.key, { param, input, slider, note, row });
    return row;
  }

  async commit(param, value) {
    const entry = this.rows.get(param.key);
    entry.note.textContent = "sending…";
    entry.row.classList.remove("refused", "accepted");
    try {
      const reply = await this.send(param.key, value);
      entry.row.classList.add("accepted");
      entry.note.textContent = `✓ ${value} ${param.unit || ""} from t = ${reply.effectiveSimTime.toFixed(3)} s`;
    } catch (error) {
      entry.row.classList.add("refused");
      entry.note.textContent = error.message;
    }
  }

  /** Shows the run's current values (from its RunInfo or a change event), unless being edited. */
  setValues(values) {
    for (const { key, number, text, value } of values) {
      const entry = this.rows.get(key);
      if (!entry) continue;
      let shown = text ?? number ?? value ?? 0;
      if (entry.param.isChoice && typeof shown === "number") shown = entry.param.choices?.[shown] ?? shown;
      if (document.activeElement !== entry.input) entry.input.value = String(shown);
      if (entry.slider && document.activeElement !== entry.slider) entry.slider.value = String(shown);
    }
  }

  clearNotes() {
    for (const entry of this.rows.values()) { entry.note.textContent = ""; entry.row.classList.remove("refused", "accepted"); }
  }
}
