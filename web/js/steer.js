// Sliders and number fields for a run's live parameters, built from the server's parameter
// list: R, delta l and the regulator's target speed first, the controller gains next, the
// other live settings last. A slider spans the parameter's range as the server states it (for
// a range a hundred times wider than the value, a span around the value that grows with what is
// typed) in steps that suit the unit. One gesture is one change: a drag, or a burst of arrow
// presses, sends one setParams when it settles; a typed value when the field is committed. The
// server's acknowledgement (with the simulated time it took effect) or its refusal is shown next
// to the field; a refused value goes back to the run's, the message saying so.
import { h, rangeText } from "./dom.js";

const PRIMARY = ["stance_force", "leg_extension", "target_speed"];
const LABELS = { stance_force: "R", leg_extension: "Δl", target_speed: "target speed" };
const isGain = (key) => /_k[pdi]$/.test(key);

/** Milliseconds a slider must stay still before its value is sent: the end of a gesture. */
export const SETTLE_MS = 400;

// keyboard steps for a unit, where a round step of the span would be too coarse or too fine
const UNIT_STEPS = { N: 10, m: 0.001, rad: 0.005, "m/s": 0.05, s: 0.001 };

/** A round step (1, 0.1, 0.01, …) of about 1/200 of `span`, unless the unit has its own. */
function stepFor(param, span) {
  const own = UNIT_STEPS[param.unit];
  const round = 10 ** Math.floor(Math.log10(span / 200));
  return own && own <= span / 20 ? own : round;
}

/** The slider's span: the parameter's range, or a span around the value when that is huge. */
export function sliderRange(param, value = Number(param.defaultValue)) {
  // an infinite maximum (friction's "inf") comes as the text "Infinity": Number() reads it
  const min = Number(param.min ?? 0), max = Number(param.max ?? 1);
  let lo = min, hi = max;
  const finite = (x) => (Number.isFinite(x) ? x : NaN);
  const scale = Math.abs(finite(Number(param.defaultValue))) || Math.abs(finite(value)) || 1;
  const huge = hi - lo > 100 * scale;
  if (huge) {
    // from the range's low end (or a span below the value) to ten times the value
    const v = Number.isFinite(value) ? value : scale;
    hi = Math.min(max, Math.max(10 * scale, 2 * Math.abs(v)));
    lo = Math.max(min, Math.min(v, 0) - (hi - Math.max(v, 0)));
    if (min >= 0) lo = min;
  }
  const step = stepFor(param, hi - lo);
  // an excluded minimum is not offered: the slider starts a step above it
  // (the next multiple of the step, so that the slider's values stay round: R above m g = 719.07 N
  // starts at 720 N)
  if (param.minExclusive && lo === min) lo = (Math.floor(min / step + 1e-9) + 1) * step;
  return { lo, hi, step, huge };
}

const decimals = (step) => Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
const unitText = (unit) => (unit && unit !== "1" ? unit : "");

export class SteerPanel {
  /** @param {object[]} params the hello reply's parameter list; @param {(key, value) => Promise} send */
  constructor(params, send) {
    this.send = send;
    this.rows = new Map();
    // a push has its own control (push.js): its force is two parameters the run sets and clears
    const live = params.filter((p) => p.live && !p.key.startsWith("push_force_"));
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
    let input, slider = null, range = null;
    if (param.isChoice) {
      input = h("select", { name: param.key, "aria-label": label },
        (param.choices || []).map((c) => h("option", { value: c }, c)));
      input.addEventListener("change", () => this.commit(param, input.value));
    } else {
      range = sliderRange(param);
      const { lo, hi, step } = range;
      slider = h("input", { type: "range", name: `${param.key}-slider`, min: lo, max: hi, step, "aria-label": `${label} slider`,
                            "aria-valuetext": "" });
      // a range open above (friction) takes "inf" too, so its field is text
      const openAbove = Number(param.max) === Infinity;
      input = h("input", { type: openAbove ? "text" : "number", name: param.key, step: "any", "aria-label": label, inputmode: "decimal" });
      const sliderValue = () => Number(Number(slider.value).toFixed(decimals(this.rows.get(param.key).range.step)));
      slider.addEventListener("input", () => { input.value = String(sliderValue()); this.settle(param, sliderValue()); });
      slider.addEventListener("change", () => this.settle(param, sliderValue()));
      // a held pointer is one gesture however long it moves
      slider.addEventListener("pointerdown", () => { this.rows.get(param.key).held = true; });
      slider.addEventListener("pointerup", () => { this.rows.get(param.key).held = false; this.settle(param, sliderValue()); });
      slider.addEventListener("blur", () => this.flush(param));
      const read = (text) => (/^\s*\+?inf(inity)?\s*$/i.test(text) && openAbove ? Infinity : text === "" ? NaN : Number(text));
      input.addEventListener("change", () => this.commit(param, read(input.value)));
    }
    const row = h("div", { class: "steer-row", dataset: { key: param.key }, title: param.description },
      h("label", {}, label, h("span", { class: "range" }, rangeText(param))),
      h("div", { class: "steer-inputs" }, slider, input, unitText(param.unit) ? h("span", { class: "unit" }, param.unit) : null),
      note);
    if (slider) row.dataset.sliderMin = String(range.lo), row.dataset.sliderMax = String(range.hi), row.dataset.sliderStep = String(range.step);
    this.rows.set(param.key, { param, input, slider, note, row, range, timer: null, pending: null, held: false, shown: undefined });
    return row;
  }

  /** A slider moved: its value is sent once it has stayed still SETTLE_MS (and is let go). */
  settle(param, value) {
    const entry = this.rows.get(param.key);
    entry.pending = value;
    clearTimeout(entry.timer);
    entry.timer = setTimeout(() => { if (!entry.held) this.flush(param); }, SETTLE_MS);
  }

  /** Sends a slider's settled value now, if one waits. */
  flush(param) {
    const entry = this.rows.get(param.key);
    clearTimeout(entry.timer);
    entry.timer = null;
    if (entry.pending === null) return;
    const value = entry.pending;
    entry.pending = null;
    this.commit(param, value);
  }

  /** A huge range's slider spans the value shown. */
  fit(entry, value) {
    if (!entry.slider || !entry.range.huge || !Number.isFinite(value)) return;
    if (value >= entry.range.lo && value <= entry.range.hi) return;
    entry.range = sliderRange(entry.param, value);
    Object.assign(entry.slider, { min: entry.range.lo, max: entry.range.hi, step: entry.range.step });
    entry.row.dataset.sliderMin = String(entry.range.lo);
    entry.row.dataset.sliderMax = String(entry.range.hi);
    entry.row.dataset.sliderStep = String(entry.range.step);
  }

  async commit(param, value) {
    const entry = this.rows.get(param.key);
    // a new change: an older refusal elsewhere is not this one's
    for (const other of this.rows.values()) {
      if (other !== entry && other.row.classList.contains("refused")) { other.note.textContent = ""; other.row.classList.remove("refused", "reverted"); }
    }
    entry.note.textContent = "sending…";
    entry.row.classList.remove("refused", "accepted", "reverted");
    try {
      const reply = await this.send(param.key, value);
      entry.row.classList.add("accepted");
      entry.note.textContent = `✓ ${value} ${unitText(param.unit)} from t = ${(reply.effectiveSimTime ?? 0).toFixed(3)} s`;
      entry.shown = value;
    } catch (error) {
      entry.row.classList.add("refused");
      // the field goes back to the run's value, and the message says what it still is
      if (entry.shown !== undefined) {
        entry.input.value = String(entry.shown);  // the change was committed: nothing typed is lost
        if (entry.slider) entry.slider.value = String(entry.shown);
        entry.row.classList.add("reverted");
        entry.note.textContent = `${error.message} (still ${entry.shown}${unitText(param.unit) ? ` ${param.unit}` : ""})`;
      } else {
        entry.note.textContent = error.message;
      }
    }
  }

  /** Shows the run's current values (from its RunInfo or a change event), unless being edited. */
  setValues(values) {
    for (const { key, number, text, value } of values) {
      const entry = this.rows.get(key);
      if (!entry) continue;
      let shown = text ?? number ?? value ?? 0;
      if (entry.param.isChoice && typeof shown === "number") shown = entry.param.choices?.[shown] ?? shown;
      entry.shown = shown;
      if (document.activeElement !== entry.input) {
        entry.input.value = String(shown);
        if (entry.row.classList.contains("refused")) entry.row.classList.add("reverted");
      }
      if (entry.slider && document.activeElement !== entry.slider && entry.pending === null) {
        this.fit(entry, Number(shown));
        entry.slider.value = String(shown);
      }
    }
  }

  clearNotes() {
    for (const entry of this.rows.values()) {
      clearTimeout(entry.timer);
      entry.pending = null;
      entry.note.textContent = "";
      entry.row.classList.remove("refused", "accepted", "reverted");
    }
  }

  /** After a reconnect: a note that only said the connection was lost is stale. */
  clearDisconnected() {
    for (const entry of this.rows.values()) {
      if (/not connected|connection to the server lost/.test(entry.note.textContent)) {
        entry.note.textContent = "";
        entry.row.classList.remove("refused", "reverted");
      }
    }
  }
}
