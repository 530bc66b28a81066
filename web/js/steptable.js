// The last few steps of a run as a table, newest on top, from the step objects of its
// TOUCHDOWN, LIFTOFF and STEP_COMPLETE events (a step's row fills in as its stance and flight
// end). Column names, units and descriptions come from the server's hello (stepMetrics), so a
// metric the server adds needs no change here beyond choosing to show it.
import { h } from "./dom.js";

const MAX_ROWS = 12;

// the metrics shown, by StepMetrics field name: a short label and the digits to show
const SHOWN = [
  { name: "index", label: "#", digits: 0 },
  { name: "leg", label: "leg", digits: 0 },
  { name: "vx_i", label: "vxᵢ", digits: 3 },
  { name: "vz_i", label: "vzᵢ", digits: 3 },
  { name: "theta_o", label: "θ₀", digits: 3 },
  { name: "eri", label: "ERI", digits: 3 },
  { name: "eta_measured", label: "η meas.", digits: 3 },
  { name: "t_contact", label: "t contact", digits: 3 },
  { name: "t_flight", label: "t flight", digits: 3 },
  { name: "max_grf_leg_angle", label: "max GRF–leg ∠", digits: 3 },
];

// what a server too old to list its step metrics sends, by the same names
const FALLBACK = {
  index: { jsonName: "index", unit: "" }, leg: { jsonName: "leg", unit: "" },
  vx_i: { jsonName: "vxI", unit: "m/s" }, vz_i: { jsonName: "vzI", unit: "m/s" },
  theta_o: { jsonName: "thetaO", unit: "rad" }, eri: { jsonName: "eri", unit: "" },
  eta_measured: { jsonName: "etaMeasured", unit: "" }, t_contact: { jsonName: "tContact", unit: "s" },
  t_flight: { jsonName: "tFlight", unit: "s" }, max_grf_leg_angle: { jsonName: "maxGrfLegAngle", unit: "rad" },
};

export class StepTable {
  /** @param {object[]|undefined} serverFields HelloReply.stepMetrics */
  constructor(serverFields) {
    const byName = new Map((serverFields || []).map((f) => [f.name, f]));
    this.columns = SHOWN.map((c) => {
      const f = byName.get(c.name) || FALLBACK[c.name];
      return { ...c, jsonName: f.jsonName, unit: f.unit || "", description: f.description || "" };
    });
    this.rows = new Map();  // step index -> step object, newest last
    this.dirty = true;
    this.body = h("tbody");
    this.element = h("figure", { class: "step-table", "data-step-table": "" },
      h("figcaption", {}, `Last ${MAX_ROWS} steps`),
      h("div", { class: "table-scroll" },
        h("table", {},
          h("thead", {}, h("tr", {}, this.columns.map((c) =>
            h("th", { title: c.description, "data-column": c.name }, c.label,
              c.unit ? h("span", { class: "unit" }, ` ${c.unit}`) : null)))),
          this.body)));
  }

  /** A step object of an event or of RunInfo.lastStep (proto3 JSON: zero values left out). */
  add(step) {
    if (!step) return;
    const index = step.index ?? 0;
    this.rows.delete(index);
    this.rows.set(index, step);
    while (this.rows.size > MAX_ROWS) this.rows.delete(this.rows.keys().next().value);
    this.dirty = true;
  }

  reset() {
    this.rows.clear();
    this.dirty = true;
  }

  /** Called from the animation frame. */
  render() {
    if (!this.dirty) return;
    this.dirty = false;
    const steps = [...this.rows.values()].sort((a, b) => (b.index ?? 0) - (a.index ?? 0));
    this.body.replaceChildren(...steps.map((step) => h("tr", { "data-index": step.index ?? 0 },
      this.columns.map((c) => h("td", { "data-column": c.name }, cell(step[c.jsonName] ?? 0, c.digits))))));
    this.element.dataset.rows = String(steps.length);
  }
}

// a number not known yet comes as "NaN"
function cell(value, digits) {
  const v = typeof value === "number" ? value : Number(value);
  return Number.isFinite(v) ? v.toFixed(digits) : "–";
}
