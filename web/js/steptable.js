// Every step of a run as a table, newest on top (in a box that scrolls), from the step objects
// of its TOUCHDOWN, LIFTOFF and STEP_COMPLETE events (a step's row fills in as its stance and
// flight end). Only the rows that changed are rebuilt on the animation frame, so a long run's
// thousands of steps cost nothing per frame. Column names, units and descriptions come from the server's hello (stepMetrics), so a
// metric the server adds needs no change here beyond choosing to show it.
import { h } from "./dom.js";

const MAX_ROWS = 20000;  // a bound on the page's memory: a 2-hour run has about as many steps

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
  { name: "grf_off_axis_share", label: "GRF off-axis share", digits: 3 },
];

// what a server too old to list its step metrics sends, by the same names
const FALLBACK = {
  index: { jsonName: "index", unit: "" }, leg: { jsonName: "leg", unit: "" },
  vx_i: { jsonName: "vxI", unit: "m/s" }, vz_i: { jsonName: "vzI", unit: "m/s" },
  theta_o: { jsonName: "thetaO", unit: "rad" }, eri: { jsonName: "eri", unit: "" },
  eta_measured: { jsonName: "etaMeasured", unit: "" }, t_contact: { jsonName: "tContact", unit: "s" },
  t_flight: { jsonName: "tFlight", unit: "s" }, max_grf_leg_angle: { jsonName: "maxGrfLegAngle", unit: "rad" },
  grf_off_axis_share: { jsonName: "grfOffAxisShare", unit: "" },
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
    this.changed = new Set();  // step indices whose row is to be (re)built
    this.elements = new Map(); // step index -> its <tr>
    this.cleared = true;
    this.dirty = true;
    this.body = h("tbody");
    this.element = h("figure", { class: "step-table", "data-step-table": "" },
      this.caption = h("figcaption", {}, "Steps"),
      h("div", { class: "table-scroll step-scroll" },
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
    this.rows.set(index, step);
    this.changed.add(index);
    while (this.rows.size > MAX_ROWS) {
      const oldest = this.rows.keys().next().value;
      this.rows.delete(oldest);
      this.changed.add(oldest);
    }
    this.dirty = true;
  }

  reset() {
    this.rows.clear();
    this.changed.clear();
    this.cleared = true;
    this.dirty = true;
  }

  /** Called from the animation frame. */
  render() {
    if (!this.dirty) return;
    this.dirty = false;
    if (this.cleared) {
      this.cleared = false;
      this.elements.clear();
      this.body.replaceChildren();
      for (const index of this.rows.keys()) this.changed.add(index);
    }
    // newest on top: rows come in index order, so a new one usually goes first
    for (const index of [...this.changed].sort((a, b) => a - b)) {
      const old = this.elements.get(index);
      const step = this.rows.get(index);
      if (!step) { old?.remove(); this.elements.delete(index); continue; }
      const row = h("tr", { "data-index": index },
        this.columns.map((c) => h("td", { "data-column": c.name }, cell(step[c.jsonName] ?? 0, c.digits))));
      if (old) old.replaceWith(row);
      else {
        let next = this.body.firstElementChild;
        while (next && Number(next.dataset.index) > index) next = next.nextElementSibling;
        this.body.insertBefore(row, next);
      }
      this.elements.set(index, row);
    }
    this.changed.clear();
    this.element.dataset.rows = String(this.rows.size);
    this.caption.textContent = `Steps (${this.rows.size}), newest first`;
  }
}

// a number not known yet comes as "NaN"
function cell(value, digits) {
  const v = typeof value === "number" ? value : Number(value);
  return Number.isFinite(v) ? v.toFixed(digits) : "–";
}
