// The paper's plots of one run, live: CM velocity against time (Fig. 11), the ERI per step
// (Fig. 11), the GRF direction against the leg angle in stance (Fig. 12), and the forward speed
// per step with the regulator's target (Fig. 13). Data is kept columnar (uPlot's format),
// appended as the stream arrives and handed to uPlot only from the animation frame.
// Live parameter changes are drawn on the time plots as labelled vertical lines at the
// simulated time they took effect. A pane that joins a run fills the plots with the run's past
// first (the server replays it): PAST_S says how much of it the plots can show.
import uPlot from "../vendor/uPlot.esm.js";

// simulated time each time plot shows, s, ending at the newest frame
const VELOCITY_WINDOW_S = 6;
const ERI_WINDOW_S = 30;
const SPEED_WINDOW_S = 60;
/** The run's past worth asking for when a pane joins it, s: what the widest time plot shows. */
export const PAST_S = Math.max(VELOCITY_WINDOW_S, ERI_WINDOW_S, SPEED_WINDOW_S);
// the live settings the plotted target speed depends on
const TARGET_KEYS = ["target_speed", "controller"];

/** A y range at least `min_span` wide around the data (and a default when there is none). */
function paddedRange(minSpan) {
  return (u, lo, hi) => {
    if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [0, 1];
    const pad = Math.max(minSpan - (hi - lo), 0) / 2 + 0.05 * (hi - lo);
    return [lo - pad, hi + pad];
  };
}

const DEG = 180 / Math.PI;

/** A growing set of columns with a cap; the oldest rows fall off. */
class Columns {
  constructor(count, cap) { this.cols = Array.from({ length: count }, () => []); this.cap = cap; }
  push(...values) {
    values.forEach((v, i) => this.cols[i].push(v));
    if (this.cols[0].length > this.cap) for (const c of this.cols) c.splice(0, c.length - this.cap);
  }
  clear() { for (const c of this.cols) c.length = 0; }
  get length() { return this.cols[0].length; }
}

function markerPlugin(getMarks) {
  return {
    hooks: {
      draw: [(u) => {
        const ctx = u.ctx, { top, height } = u.bbox;
        ctx.save();
        ctx.font = `${Math.round(10 * devicePixelRatio)}px system-ui, sans-serif`;
        ctx.textAlign = "left";
        let lastX = -Infinity, stack = 0;
        for (const mark of getMarks()) {
          if (mark.t < u.scales.x.min || mark.t > u.scales.x.max) continue;
          const x = Math.round(u.valToPos(mark.t, "x", true));
          // marks close together stack their labels downwards; beyond four, only the line
          stack = x - lastX < 80 * devicePixelRatio ? stack + 1 : 0;
          lastX = x;
          ctx.strokeStyle = "#9b2c8f"; ctx.fillStyle = "#9b2c8f";
          ctx.lineWidth = devicePixelRatio;
          ctx.setLineDash([4 * devicePixelRatio, 3 * devicePixelRatio]);
          ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
          if (stack < 4) ctx.fillText(mark.label, x + 3 * devicePixelRatio, top + (12 + 12 * stack) * devicePixelRatio);
        }
        ctx.restore();
      }],
    },
  };
}

const number = (digits, unit = "") => (u, v) => (v == null || Number.isNaN(v) ? "–" : `${v.toFixed(digits)}${unit}`);

export class RunPlots {
  /** @param {HTMLElement} host element that receives one chart per plot */
  constructor(host) {
    this.host = host;
    this.marks = [];
    this.velocity = new Columns(3, 4000);     // t, vx, vz
    this.eri = new Columns(2, 600);           // t touchdown, ERI
    this.grf = new Columns(2, 400);           // stance leg angle, GRF direction (deg)
    this.speed = new Columns(3, 600);         // t, stride-average speed, target speed
    this.dirty = false;
    this.lastTouchdown = null;                // {t, x} of the last touchdown, for stride speed
    this.targetSpeed = null;
    this.regulated = true;
    this.pastFrom = 0;                        // where the replayed past began, s
    this.assumed = new Set();                 // of TARGET_KEYS, those only assumed since then
    this.start = null;                        // {t, [key]: value or undefined if unknown} then
    const plugins = [markerPlugin(() => this.marks)];
    const timeAxis = { label: "sim time (s)", values: (u, ticks) => ticks.map((t) => t.toFixed(1)) };
    this.charts = {
      velocity: this.chart("velocity", "CM velocity", {
        series: [{ label: "t (s)", value: number(3, " s") },
                 { label: "vx", stroke: "#1f77b4", width: 1.5, value: number(3, " m/s") },
                 { label: "vz", stroke: "#e76f51", width: 1.5, value: number(3, " m/s") }],
        axes: [timeAxis, { label: "vx, vz (m/s)" }],
        scales: { y: { range: paddedRange(0.25) } },
        plugins,
      }),
      eri: this.chart("eri", "ERI per step", {
        series: [{ label: "touchdown t (s)", value: number(3, " s") },
                 { label: "ERI", stroke: "#6a4c93", width: 1, points: { show: true, size: 6, fill: "#6a4c93" }, value: number(4) }],
        axes: [timeAxis, { label: "ERI" }],
        scales: { y: { range: (u, lo, hi) => Number.isFinite(lo) && Number.isFinite(hi)
          ? [Math.min(0.8, lo), Math.max(1.2, hi)] : [0.8, 1.2] } },
        plugins,
      }),
      grf: this.chart("grf", "GRF direction vs leg angle, stance", {
        series: [{ label: "leg angle", value: number(2, "°") },
                 { label: "GRF direction", stroke: "#2a9d8f", paths: () => null, points: { show: true, size: 4, fill: "#2a9d8f" }, value: number(2, "°") },
                 { label: "along the leg", stroke: "#bbb", width: 1, dash: [4, 4], points: { show: false }, value: number(2, "°") }],
        axes: [{ label: "stance leg angle from vertical (deg)" }, { label: "GRF angle (deg)" }],
        scales: { x: { time: false } },
      }),
      speed: this.chart("speed", "Forward speed per step", {
        series: [{ label: "t (s)", value: number(3, " s") },
                 { label: "stride speed", stroke: "#264653", width: 1.5, points: { show: true, size: 4 }, value: number(3, " m/s") },
                 { label: "target speed (regulated)", stroke: "#e9c46a", width: 2, dash: [6, 4], paths: uPlot.paths.stepped({ align: 1 }), value: number(2, " m/s") }],
        axes: [timeAxis, { label: "speed (m/s)" }],
        // a regulated run holds its target to the millimetre per second: keep a visible span
        scales: { y: { range: paddedRange(0.25) } },
        plugins,
      }),
    };
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(host);
  }

  chart(name, title, opts) {
    const box = document.createElement("figure");
    box.className = `plot plot-${name}`;
    box.dataset.plot = name;
    box.dataset.points = "0";
    this.host.append(box);
    const { scales = {}, ...rest } = opts;
    const chart = new uPlot({ title, width: 300, height: 170, legend: { live: true },
                              cursor: { drag: { x: false, y: false } }, ...rest,
                              scales: { x: { time: false }, ...scales } },
                            [[], ...opts.series.slice(1).map(() => [])], box);
    chart.box = box;
    return chart;
  }

  resize() {
    for (const chart of Object.values(this.charts)) {
      const width = Math.max(200, Math.floor(chart.box.clientWidth));
      if (Math.abs(width - chart.width) > 1) chart.setSize({ width, height: width < 360 ? 170 : 210 });
    }
  }

  reset() {
    for (const c of [this.velocity, this.eri, this.grf, this.speed]) c.clear();
    this.marks = [];
    this.lastTouchdown = null;
    this.assumed.clear();
    this.start = null;
    this.dirty = true;
  }

  /**
   * The run's target speed from now on; `at`, the simulated time of a change streamed (live or
   * replayed), settles what the past had (see beginPast).
   */
  setTargetSpeed(v, at) { this.settle("target_speed", at); this.targetSpeed = v; }
  /** The target speed is the regulator's: drawn only while the run's controller is "regulated". */
  setRegulated(on, at) { this.settle("controller", at); this.regulated = on; }

  /**
   * The run's past streams in from simulated time `t`. The target speed and controller held here
   * are then the run's current ones: when `assumed`, they are taken to have held since `t`, and
   * a change of one in that past makes the target drawn for the strides before it unknown (the
   * stream says what a setting became, not what it was).
   */
  beginPast(t, assumed) {
    this.pastFrom = t;
    this.assumed = new Set(assumed ? TARGET_KEYS : []);
    if (assumed) this.start = { t, target_speed: this.targetSpeed, controller: this.regulated };
  }

  /**
   * Clears the plots for the past replayed again from `t`. The settings found to hold at `t`
   * when it streamed in before are taken up again; any other is assumed as in beginPast.
   */
  replayPast(t) {
    const start = this.start?.t === t ? this.start : null;
    this.reset();
    if (start?.target_speed !== undefined) this.targetSpeed = start.target_speed;
    if (start?.controller !== undefined) this.regulated = start.controller;
    this.pastFrom = t;
    this.assumed = new Set(TARGET_KEYS.filter((key) => start?.[key] === undefined));
    this.start = { t, target_speed: this.targetSpeed, controller: this.regulated };
  }

  /** The past has streamed in: what was assumed of it stands. */
  endPast() { this.assumed.clear(); }

  settle(key, at) {
    if (at == null || !this.assumed.delete(key)) return;
    if (this.start) this.start[key] = undefined;
    const [t, , target] = this.speed.cols;
    for (let i = 0; i < t.length; i++) if (t[i] >= this.pastFrom && t[i] < at) target[i] = null;
    this.dirty = true;
  }

  addFrame(frame) {
    const v = frame.cmVelocity || {};
    this.velocity.push(frame.simTime, v.x ?? 0, v.z ?? 0);
    if (frame.phase === "PHASE_STANCE") {
      const leg = frame.stanceLeg ?? 0;
      const legAngle = (frame.legAngle?.[leg] ?? 0) * DEG;
      // the GRF's line, measured like the leg: from vertical, positive with the foot ahead
      const grf = frame.grf || {};
      const grfAngle = Math.atan2(-(grf.x ?? 0), grf.z ?? 0) * DEG;
      this.grf.push(legAngle, grfAngle);
    }
    this.lastCmX = frame.cm?.x ?? 0;
    this.lastTime = frame.simTime;
    this.dirty = true;
  }

  /** A touchdown: its ERI, and the stride-average speed since the previous touchdown. */
  addTouchdown(step, cmX) {
    if (this.eri.length && step.tTouchdown <= this.eri.cols[0][this.eri.length - 1]) return;  // seen already
    this.eri.push(step.tTouchdown, numberOrNaN(step.eri));
    if (this.lastTouchdown && cmX != null) {
      const dt = step.tTouchdown - this.lastTouchdown.t;
      if (dt > 0) this.speed.push(step.tTouchdown, (cmX - this.lastTouchdown.x) / dt,
                                   this.regulated ? (this.targetSpeed ?? NaN) : null);
    }
    this.lastTouchdown = cmX == null ? null : { t: step.tTouchdown, x: cmX };
    this.dirty = true;
  }

  addMark(t, label) {
    this.marks.push({ t, label });
    if (this.marks.length > 200) this.marks.shift();
    this.dirty = true;
  }

  /** Called from requestAnimationFrame: hands the newest columns to uPlot. */
  render() {
    // plots need not follow every animation frame: about 20 redraws a second read as live
    const now = performance.now();
    if (!this.dirty || now - (this.renderedAt ?? 0) < 50) return;
    this.renderedAt = now;
    this.dirty = false;
    const simNow = this.lastTime ?? 0;
    const velocity = this.velocity.cols;
    this.charts.velocity.batch(() => {
      this.charts.velocity.setData(velocity, false);
      this.charts.velocity.setScale("x", { min: Math.max(0, simNow - VELOCITY_WINDOW_S), max: Math.max(VELOCITY_WINDOW_S, simNow) });
    });
    this.charts.eri.batch(() => {
      this.charts.eri.setData(this.eri.cols, false);
      this.charts.eri.setScale("x", { min: Math.max(0, simNow - ERI_WINDOW_S), max: Math.max(ERI_WINDOW_S, simNow) });
    });
    const order = this.grf.cols[0].map((_, i) => i).sort((a, b) => this.grf.cols[0][a] - this.grf.cols[0][b]);
    const legs = order.map((i) => this.grf.cols[0][i]);
    this.charts.grf.setData([legs, order.map((i) => this.grf.cols[1][i]), legs.slice()]);
    const span = Math.max(simNow, 20);
    this.charts.speed.batch(() => {
      this.charts.speed.setData(this.speed.cols, false);
      this.charts.speed.setScale("x", { min: Math.max(0, span - SPEED_WINDOW_S), max: span });
    });
    for (const [name, columns] of [["velocity", this.velocity], ["eri", this.eri], ["grf", this.grf], ["speed", this.speed]]) {
      const box = this.charts[name].box;
      box.dataset.points = String(columns.length);
      box.dataset.marks = String(this.marks.length);
      // the simulated time (or, for the GRF, the leg angle) of the oldest and newest points held
      box.dataset.first = columns.length ? String(columns.cols[0][0]) : "";
      box.dataset.last = columns.length ? String(columns.cols[0][columns.length - 1]) : "";
    }
    // the latest points, as [touchdown time, ERI], for anyone checking the plot against the stream
    const n = this.eri.length, from = Math.max(0, n - 40);
    this.charts.eri.box.dataset.latest = JSON.stringify(this.eri.cols[0].slice(from).map((t, i) => [t, this.eri.cols[1][from + i]]));
    const m = this.speed.length, since = Math.max(0, m - 200);
    this.charts.speed.box.dataset.latest = JSON.stringify(this.speed.cols[0].slice(since).map((t, i) => [t, this.speed.cols[1][since + i], this.speed.cols[2][since + i]]));
    this.charts.velocity.box.dataset.markTimes = JSON.stringify(this.marks.map((m) => m.t));
  }
}

function numberOrNaN(v) { return typeof v === "number" ? v : Number(v); }
