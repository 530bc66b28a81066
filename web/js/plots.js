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

/**
 * Columns with a cap: a buffer of up to twice the cap, compacted in one copy when it fills (the
 * oldest rows fall off then), so a full plot costs no splice per row.
 */
class Columns {
  constructor(count, cap) { this.cols = Array.from({ length: count }, () => []); this.cap = cap; }
  push(...values) {
    values.forEach((v, i) => this.cols[i].push(v));
    const n = this.cols[0].length;
    if (n > 2 * this.cap) for (const c of this.cols) { c.copyWithin(0, n - this.cap); c.length = this.cap; }
  }
  clear() { for (const c of this.cols) c.length = 0; }
  get length() { return this.cols[0].length; }
}

/** The index of the last row of sorted `ts` at or before `t` (-1 if none). */
function lastAtOrBefore(ts, t) {
  let lo = 0, hi = ts.length - 1, found = -1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (ts[mid] <= t + 1e-9) { found = mid; lo = mid + 1; } else hi = mid - 1;
  }
  return found;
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

/** A vertical line at the time the drawing of the runner shows, when it is not the newest. */
function timeCursorPlugin(getTime) {
  return {
    hooks: {
      draw: [(u) => {
        const t = getTime();
        if (t == null || t < u.scales.x.min || t > u.scales.x.max) return;
        const ctx = u.ctx, { top, height } = u.bbox, x = Math.round(u.valToPos(t, "x", true));
        ctx.save();
        ctx.strokeStyle = "#d62828"; ctx.lineWidth = 2 * devicePixelRatio; ctx.setLineDash([]);
        ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
        ctx.restore();
      }],
    },
  };
}

/** Every RunPlots on the page, for the overlay of the compared run. */
const allPlots = new Set();
let plotsMade = 0;
const TIME_PLOTS = ["velocity", "eri", "speed"];
// the compared run's series drawn over a plot in overlay mode, by plot: its columns and styles
const OVERLAY = {
  velocity: { cols: [1, 2], series: [{ label: "vx (compared)", stroke: "#1f77b4", dash: [5, 4], width: 1.5, value: number(3, " m/s") },
                                     { label: "vz (compared)", stroke: "#e76f51", dash: [5, 4], width: 1.5, value: number(3, " m/s") }] },
  eri: { cols: [1], series: [{ label: "ERI (compared)", stroke: "#c77dff", width: 1, dash: [5, 4], points: { show: true, size: 6, fill: "#fff" }, value: number(4) }] },
  speed: { cols: [1], series: [{ label: "stride speed (compared)", stroke: "#8d99ae", width: 1.5, dash: [5, 4], points: { show: true, size: 4 }, value: number(3, " m/s") }] },
};

export class RunPlots {
  /** @param {HTMLElement} host element that receives one chart per plot */
  constructor(host) {
    this.host = host;
    this.marks = [];
    this.velocity = new Columns(5, 8000);     // t, vx, vz; CM x and vx again for the strides
    this.eri = new Columns(2, 600);           // t touchdown, ERI
    this.grf = new Columns(2, 400);           // stance leg angle, GRF direction (deg)
    this.speed = new Columns(3, 600);         // t, stride-average speed, target speed
    this.touchdowns = [];                     // {t, x, target} of the strides not yet measured
    this.frameInterval = 0.01;                // simulated time between two frames, s
    this.dirty = false;
    this.version = 0;                         // counts changes in place of the plotted data
    this.targetSpeed = null;
    this.regulated = true;
    this.pastFrom = 0;                        // where the replayed past began, s
    this.assumed = new Set();                 // of TARGET_KEYS, those only assumed since then
    this.start = null;                        // {t, [key]: value or undefined if unknown} then
    // how the time plots are windowed: "scroll" (the last seconds) or "full" (all held); a
    // frozen window stays where it was while the run goes on; a zoom (drag, wheel, shift-drag
    // to pan) overrides both until a double-click
    this.view = "scroll";
    this.frozenAt = null;
    this.zoom = { time: null, grf: null };
    this.cursorTime = null;                   // the time the runner is drawn at, when scrubbed
    this.onCursor = null;                     // (t or null) as the pointer moves over a time plot
    this.overlay = false;
    this.overlaid = null;                     // the RunPlots drawn over these, in overlay mode
    this.runLabel = "";
    this.syncKeyName = `run-plots-${++plotsMade}`;  // the time plots' cursors move together
    this.toolbar = this.makeToolbar();
    host.append(this.toolbar);
    this.overview = new Overview(this);
    host.append(this.overview.box);
    const plugins = [markerPlugin(() => this.marks), timeCursorPlugin(() => this.cursorTime)];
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
      }, "Equilibrium running index, eq. (11): e = η m vxᵢ vzᵢ / (l₀ θ₀ (R − m g)), dimensionless — the time the net stance force " +
         "needs to stop the fall, m vzᵢ / (R − m g), over the time the leg takes to sweep to vertical, l₀ θ₀ / (η vxᵢ). At 1 they " +
         "coincide: a stance symmetric about the vertical leg (equilibrium running)."),
      grf: this.chart("grf", "GRF direction vs leg angle, stance", {
        series: [{ label: "leg angle", value: number(2, "°") },
                 { label: "GRF direction", stroke: "#2a9d8f", paths: () => null, points: { show: true, size: 4, fill: "#2a9d8f" }, value: number(2, "°") },
                 { label: "along the leg", stroke: "#bbb", width: 1, dash: [4, 4], points: { show: false }, value: number(2, "°") }],
        axes: [{ label: "stance leg angle from vertical (deg)" }, { label: "GRF angle (deg)" }],
        // an empty plot keeps its axes: a default span of leg angles and GRF angles
        scales: { x: { time: false, range: (u, lo, hi) => (Number.isFinite(lo) && Number.isFinite(hi) && hi > lo ? [lo, hi] : [-30, 30]) },
                  y: { range: (u, lo, hi) => (Number.isFinite(lo) && Number.isFinite(hi) && hi > lo ? [lo - 1, hi + 1] : [-30, 30]) } },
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
    this.testHooks();
    allPlots.add(this);
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(host);
  }

  makeToolbar() {
    const button = (label, attrs, onclick) => {
      const b = document.createElement("button");
      b.type = "button"; b.textContent = label; b.onclick = onclick;
      for (const [k, v] of Object.entries(attrs)) b.setAttribute(k, v);
      return b;
    };
    const bar = document.createElement("div");
    bar.className = "plot-toolbar";
    bar.setAttribute("role", "toolbar");
    bar.setAttribute("aria-label", "plot window");
    this.scrollButton = button("Last seconds", { "data-plot-view": "scroll", "aria-pressed": "true" }, () => this.setView("scroll"));
    this.fullButton = button("Full run", { "data-plot-view": "full", "aria-pressed": "false" }, () => this.setView("full"));
    this.freezeButton = button("Pause scroll", { "data-plot-action": "freeze", "aria-pressed": "false" }, () => this.setFrozen(this.frozenAt == null));
    this.overlayButton = button("Overlay the compared run", { "data-plot-action": "overlay", "aria-pressed": "false", hidden: "" }, () => this.setOverlay(!this.overlay));
    const hint = document.createElement("span");
    hint.className = "plot-hint";
    hint.textContent = "drag or wheel: zoom · shift-drag: pan · double-click: reset";
    bar.append(this.scrollButton, this.fullButton, this.freezeButton, this.overlayButton, hint);
    return bar;
  }

  setView(view) {
    this.view = view;
    this.scrollButton.setAttribute("aria-pressed", String(view === "scroll"));
    this.fullButton.setAttribute("aria-pressed", String(view === "full"));
    this.zoom.time = null;
    this.invalidate();
  }

  /** Stops the time plots' window where it is (the run goes on), or lets it follow again. */
  setFrozen(on) { this.freezeAt(on ? (this.lastTime ?? 0) : null); }

  /** The time plots' windows end at simulated time `end` while the run goes on (null: follow it). */
  freezeAt(end) {
    this.frozenAt = end;
    const on = end != null;
    this.freezeButton.setAttribute("aria-pressed", String(on));
    this.freezeButton.textContent = on ? "Follow the run" : "Pause scroll";
    this.invalidate();
  }

  /**
   * Moves the time plots' window to be centred on simulated time `t` (from the overview): a
   * zoomed window keeps its width; the scrolling windows stop there, each keeping its own span,
   * and follow the run again when moved to its end. The full-run view gives way to the window.
   */
  moveWindowTo(t) {
    const last = this.lastTime ?? 0, first = this.velocity.length ? this.velocity.cols[0][0] : 0;
    if (this.zoom.time) {
      const w = this.zoom.time.max - this.zoom.time.min;
      const min = Math.min(Math.max(t - w / 2, first), Math.max(first, last - w));
      this.zoom.time = { min, max: min + w };
      this.invalidate();
      return;
    }
    if (this.view === "full") this.setView("scroll");
    const end = t + VELOCITY_WINDOW_S / 2;
    if (end >= last - VELOCITY_WINDOW_S * 0.02) this.freezeAt(null);
    else this.freezeAt(Math.max(end, Math.min(first + VELOCITY_WINDOW_S, last)));
  }

  /** Draws the compared pane's run over these plots (shared axes, both in simulated time from 0). */
  setOverlay(on) {
    this.overlay = on;
    this.overlayButton.setAttribute("aria-pressed", String(on));
    this.invalidate();
  }

  /** The other pane's plots on the page, if any. */
  partner() {
    for (const p of allPlots) if (p !== this && p.host.isConnected) return p;
    return null;
  }

  chart(name, title, opts, caption) {
    const box = document.createElement("figure");
    box.className = `plot plot-${name}`;
    box.dataset.plot = name;
    box.dataset.points = "0";
    this.host.append(box);
    const timed = TIME_PLOTS.includes(name);
    const { scales = {}, ...rest } = opts;
    const chart = new uPlot({ title, width: 300, height: 170, legend: { live: true },
                              cursor: { drag: { x: true, y: false, setScale: false },
                                        bind: { dblclick: () => null },
                                        ...(timed ? { sync: { key: this.syncKeyName, setSeries: false } } : {}) },
                              ...rest,
                              hooks: { setCursor: [(u) => { if (timed) this.cursorMoved(u); }] },
                              scales: { x: { time: false }, ...scales } },
                            [[], ...opts.series.slice(1).map(() => [])], box);
    chart.box = box;
    chart.plotName = name;
    chart.baseSeries = opts.series.length;
    this.bindZoom(chart, timed ? "time" : "grf");
    const tools = document.createElement("div");
    tools.className = "plot-tools";
    const png = document.createElement("button");
    png.type = "button";
    png.textContent = "PNG";
    png.dataset.export = name;
    png.setAttribute("aria-label", `download the ${title} plot as PNG`);
    png.onclick = () => this.exportPng(name);
    tools.append(png);
    box.prepend(tools);
    if (caption) {
      const c = document.createElement("figcaption");
      c.className = "plot-caption";
      c.textContent = caption;
      box.append(c);
    }
    return chart;
  }

  cursorMoved(u) {
    const left = u.cursor.left;
    const t = left == null || left < 0 ? null : u.posToVal(left, "x");
    this.onCursor?.(t);
  }

  /** Drag to zoom, wheel to zoom about the pointer, shift-drag to pan, double-click to reset. */
  bindZoom(chart, key) {
    const over = chart.over;
    const range = () => [chart.scales.x.min, chart.scales.x.max];
    const valAt = (clientX) => chart.posToVal(clientX - over.getBoundingClientRect().left, "x");
    chart.root.addEventListener("mousedown", (e) => {
      if (e.button !== 0 || !over.contains(e.target)) return;
      const startX = e.clientX, [min0, max0] = range();
      if (e.shiftKey) {
        // pan: the window follows the pointer; uPlot's selection is not started
        e.stopPropagation(); e.preventDefault();
        const move = (m) => {
          const perPx = (max0 - min0) / over.clientWidth, d = (m.clientX - startX) * perPx;
          this.zoom[key] = { min: min0 - d, max: max0 - d };
          this.invalidate();
        };
        const up = () => { window.removeEventListener("mousemove", move); window.removeEventListener("mouseup", up); };
        window.addEventListener("mousemove", move);
        window.addEventListener("mouseup", up);
        return;
      }
      const up = (m) => {
        window.removeEventListener("mouseup", up, true);
        chart.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
        if (Math.abs(m.clientX - startX) < 5) return;
        const a = valAt(Math.min(startX, m.clientX)), b = valAt(Math.max(startX, m.clientX));
        this.zoom[key] = { min: a, max: b };
        this.invalidate();
      };
      window.addEventListener("mouseup", up, true);
    }, true);
    over.addEventListener("wheel", (e) => {
      e.preventDefault();
      const [min, max] = range(), at = valAt(e.clientX), f = e.deltaY > 0 ? 1.25 : 0.8;
      this.zoom[key] = { min: at - (at - min) * f, max: at + (max - at) * f };
      this.invalidate();
    }, { passive: false });
    over.addEventListener("dblclick", () => { this.zoom[key] = null; this.invalidate(); });
  }

  /** Downloads one plot as a PNG: its title, the chart and its legend as drawn. */
  exportPng(name) {
    const chart = this.charts[name];
    const src = chart.ctx.canvas, ratio = devicePixelRatio || 1;
    const titleH = Math.round(24 * ratio);
    const out = document.createElement("canvas");
    out.width = src.width; out.height = src.height + titleH;
    const ctx = out.getContext("2d");
    ctx.fillStyle = "#fff"; ctx.fillRect(0, 0, out.width, out.height);
    ctx.fillStyle = "#222"; ctx.font = `600 ${Math.round(13 * ratio)}px system-ui, sans-serif`;
    ctx.textBaseline = "middle";
    ctx.fillText(`${chart.root.querySelector(".u-title")?.textContent ?? name}${this.runLabel ? ` — ${this.runLabel}` : ""}`, 8 * ratio, titleH / 2);
    ctx.drawImage(src, 0, titleH);
    out.toBlob((blob) => {
      const a = document.createElement("a");
      a.href = URL.createObjectURL(blob);
      a.download = `${this.runLabel || "run"}-${name}.png`;
      document.body.append(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(a.href), 10000);
    }, "image/png");
  }

  /**
   * What the tests read, computed only when asked (no serialisation per render): the latest
   * points of a plot, its marks' times, its x range and the compared run it overlays.
   */
  testHooks() {
    const n = (c, max) => Math.max(0, c.length - max);
    const hooks = {
      eri: { latest: () => { const from = n(this.eri, 40); return this.eri.cols[0].slice(from).map((t, i) => [t, this.eri.cols[1][from + i]]); } },
      speed: { latest: () => { const from = n(this.speed, 200); return this.speed.cols[0].slice(from).map((t, i) => [t, this.speed.cols[1][from + i], this.speed.cols[2][from + i]]); } },
      velocity: { "mark-times": () => this.marks.map((m) => m.t) },
    };
    for (const [name, chart] of Object.entries(this.charts)) {
      chart.box.plotHook = (key) => {
        if (key === "x-range") return [chart.scales.x.min, chart.scales.x.max];
        if (key === "overlay") return chart.series.length > chart.baseSeries ? { series: chart.series.length - chart.baseSeries, points: chart.data[0].length } : null;
        if (key === "cursor") return this.cursorTime;
        return hooks[name]?.[key]?.() ?? null;
      };
    }
  }

  resize() {
    for (const chart of Object.values(this.charts)) {
      const width = Math.max(200, Math.floor(chart.box.clientWidth));
      if (Math.abs(width - chart.width) > 1) chart.setSize({ width, height: width < 360 ? 170 : 210 });
    }
  }

  reset() {
    for (const c of [this.velocity, this.eri, this.grf, this.speed]) c.clear();
    this.overview.clear();
    this.marks = [];
    this.touchdowns = [];
    this.assumed.clear();
    this.start = null;
    this.cursorTime = null;
    this.version++;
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
    for (const td of this.touchdowns) if (td.t >= this.pastFrom && td.t < at) td.target = null;
    this.version++;
    this.dirty = true;
  }

  addFrame(frame) {
    const v = frame.cmVelocity || {};
    this.velocity.push(frame.simTime, v.x ?? 0, v.z ?? 0, frame.cm?.x ?? 0, v.x ?? 0);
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
    if (this.touchdowns.length) this.measureStrides();
    this.dirty = true;
  }

  /**
   * The CM's x at touchdown time `t`, from the frames on the subscription's grid: the flight
   * frame at most one interval before it carried forward at its velocity (the flight is
   * ballistic: exact), or between the frames around it; null when frames around it were lost.
   */
  cmXAt(t) {
    const [ts, , , xs, vxs] = this.velocity.cols;
    const i = lastAtOrBefore(ts, t);
    const gap = this.frameInterval * 1.5 + 1e-9;
    if (i >= 0 && t - ts[i] <= gap) return xs[i] + vxs[i] * (t - ts[i]);
    if (i < 0 || i + 1 >= ts.length) return undefined;  // its frames may still come
    if (ts[i + 1] - ts[i] <= gap) return xs[i] + (xs[i + 1] - xs[i]) * (t - ts[i]) / (ts[i + 1] - ts[i]);
    return null;
  }

  /** Strides whose touchdowns' CM positions the frames now give: their speed is plotted. */
  measureStrides() {
    const tds = this.touchdowns;
    for (const td of tds) if (td.x === undefined) td.x = this.cmXAt(td.t);
    // the first touchdown of the list only begins a stride; a measured pair is plotted
    while (tds.length >= 2 && tds[1].x !== undefined) {
      const [a, b] = tds;
      const v = a.x != null && b.x != null ? (b.x - a.x) / (b.t - a.t) : null;
      this.speed.push(b.t, v, b.target);
      tds.shift();
    }
  }

  /**
   * A touchdown: its ERI, and the stride-average speed since the previous touchdown: the CM's
   * travel between the two touchdown times the steps give, over their difference (simulated
   * time, whatever the run's pace or the frames that reached the page).
   */
  addTouchdown(step) {
    if (this.eri.length && step.tTouchdown <= this.eri.cols[0][this.eri.length - 1]) return;  // seen already
    this.eri.push(step.tTouchdown, numberOrNaN(step.eri));
    this.touchdowns.push({ t: step.tTouchdown, x: undefined, target: this.regulated ? (this.targetSpeed ?? NaN) : null });
    this.measureStrides();
    this.dirty = true;
  }

  addMark(t, label) {
    this.marks.push({ t, label });
    if (this.marks.length > 200) this.marks.shift();
    this.dirty = true;
  }

  /** The time the runner is drawn at, drawn as a cursor line on the time plots (null: none). */
  setCursorTime(t) {
    if (t === this.cursorTime) return;
    this.cursorTime = t;
    this.invalidate();
  }

  /** Something the user did: every plot is drawn again at the next animation frame. */
  invalidate() { this.dirty = true; this.renderedAt = 0; this.forced = true; }

  /** The x range a time plot of `windowS` seconds shows, unless zoomed. */
  timeRange(windowS, first) {
    if (this.zoom.time) return this.zoom.time;
    const end = this.frozenAt ?? this.lastTime ?? 0;
    if (this.view === "full") return { min: Math.min(first ?? 0, end), max: Math.max(end, (first ?? 0) + 1) };
    return { min: Math.max(0, end - windowS), max: Math.max(windowS, end) };
  }

  /** A plot's data, with the compared run's columns joined on in overlay mode. */
  overlayData(chart, own, other) {
    const spec = OVERLAY[chart.plotName];
    const want = other ? spec.series.length : 0;
    const have = chart.series.length - chart.baseSeries;
    if (want === have) {
      if (!other) return own;
    } else {
      while (chart.series.length > chart.baseSeries) chart.delSeries(chart.series.length - 1);
      if (other) {
        // the empty data first, so the chart never draws series without columns
        chart.setData([[], ...chart.series.slice(1).map(() => []), ...spec.series.map(() => [])], false);
        spec.series.forEach((s) => chart.addSeries({ ...s }));
      }
      if (!other) return own;
    }
    const joined = uPlot.join([own, [other[0], ...spec.cols.map((i) => other[i])]]);
    return joined;
  }

  /** Called from requestAnimationFrame: hands the newest columns to uPlot. */
  render() {
    // plots need not follow every animation frame: about 20 redraws a second read as live
    const now = performance.now();
    const partner = this.partner();
    if (this.overlayButton.hidden !== !partner) this.overlayButton.hidden = !partner;
    const overlaid = this.overlay && partner ? partner : null;
    if (overlaid && overlaid.renderedAt !== this.partnerRenderedAt) this.dirty = true;
    if (Boolean(overlaid) !== Boolean(this.overlaid)) this.dirty = true;
    if (!this.dirty && this.overview.pending) this.overview.render(now, this.charts.velocity.scales.x);
    if (!this.dirty || now - (this.renderedAt ?? 0) < 50) return;
    this.renderedAt = now;
    this.dirty = false;
    const forced = this.forced || Boolean(overlaid) !== Boolean(this.overlaid);
    this.forced = false;
    // the velocity plot is redrawn at each render; the others, whose points come once a step
    // or whose window moves slowly, only when their data or window changed, 5 times a second at
    // most (unless the user acted): two panes keep their frame rate
    const due = (chart, key) => {
      if (forced || chart.plotName === "velocity") { chart.drawnKey = key; chart.drawnAt = now; return true; }
      if (key === chart.drawnKey) return false;
      if (now - (chart.drawnAt ?? 0) < 200) { this.dirty = true; return false; }  // drawn at a later render
      chart.drawnKey = key; chart.drawnAt = now; return true;
    };
    this.overlaid = overlaid;
    this.partnerRenderedAt = overlaid?.renderedAt;
    const v = this.velocity.cols, vData = [v[0], v[1], v[2]];
    const first = v[0].length ? v[0][0] : this.eri.cols[0][0];
    const o = overlaid;
    const ov = o && [o.velocity.cols[0], o.velocity.cols[1], o.velocity.cols[2]];
    const timed = [["velocity", vData, ov, VELOCITY_WINDOW_S], ["eri", this.eri.cols, o?.eri.cols, ERI_WINDOW_S],
                   ["speed", this.speed.cols, o?.speed.cols, SPEED_WINDOW_S]];
    for (const [name, own, other, windowS] of timed) {
      const chart = this.charts[name];
      let range = this.timeRange(windowS, first);
      if (name === "speed" && !this.zoom.time && this.view === "scroll" && this.frozenAt == null) {
        const span = Math.max(this.lastTime ?? 0, 20);
        range = { min: Math.max(0, span - windowS), max: span };
      }
      // the window moved by less than a pixel's worth is the same window
      const px = (range.max - range.min) / Math.max(chart.bbox.width / devicePixelRatio, 1);
      if (!due(chart, `${own[0].length},${other?.[0].length},${Math.round(range.min / px)},${Math.round(range.max / px)},${this.cursorTime},${this.marks.length},${this.version}`)) continue;
      chart.batch(() => {
        chart.setData(this.overlayData(chart, own, other), false);
        chart.setScale("x", range);
      });
    }
    if (due(this.charts.grf, `${this.grf.length},${this.grf.cols[0][0]},${this.zoom.grf?.min},${this.zoom.grf?.max},${this.version}`)) this.renderGrf();
    this.overview.render(now, this.charts.velocity.scales.x);
    this.showCounts();
  }

  renderGrf() {
    const order = this.grf.cols[0].map((_, i) => i).sort((a, b) => this.grf.cols[0][a] - this.grf.cols[0][b]);
    const legs = order.map((i) => this.grf.cols[0][i]);
    this.charts.grf.batch(() => {
      this.charts.grf.setData([legs, order.map((i) => this.grf.cols[1][i]), legs.slice()]);
      if (this.zoom.grf) this.charts.grf.setScale("x", this.zoom.grf);
    });
  }

  showCounts() {
    for (const [name, columns] of [["velocity", this.velocity], ["eri", this.eri], ["grf", this.grf], ["speed", this.speed]]) {
      const d = this.charts[name].box.dataset;
      const set = (key, value) => { if (d[key] !== value) d[key] = value; };  // no needless DOM writes
      set("points", String(columns.length));
      set("marks", String(this.marks.length));
      // the simulated time (or, for the GRF, the leg angle) of the oldest and newest points held
      set("first", columns.length ? String(columns.cols[0][0]) : "");
      set("last", columns.length ? String(columns.cols[0][columns.length - 1]) : "");
      set("zoomed", String(Boolean(this.zoom[name === "grf" ? "grf" : "time"])));
    }
  }
}

function numberOrNaN(v) { return typeof v === "number" ? v : Number(v); }

const OVERVIEW_HEIGHT_PX = 44;
// the overview's trace is drawn again at most this often as the run grows, ms: the window
// marked on it moves at every render, drawn over the kept trace
const OVERVIEW_TRACE_MS = 500;

/**
 * The full-run overview: the forward CM velocity over everything the plots hold, one min-max
 * bar per pixel column, with the live changes as ticks and the velocity plot's window shaded.
 * Clicking or dragging on it moves the window (RunPlots.moveWindowTo); arrow keys step it by a
 * second, Home and End go to the start and back to following the run. Drawn on a plain canvas
 * (no chart library): the trace into an offscreen canvas when the data grew, and that copied
 * with the window over it when the window moved by a pixel or more.
 */
class Overview {
  constructor(plots) {
    this.plots = plots;
    this.box = document.createElement("figure");
    this.box.className = "plot-overview";
    this.box.dataset.plot = "overview";
    this.canvas = document.createElement("canvas");
    this.canvas.tabIndex = 0;
    this.canvas.setAttribute("role", "slider");
    this.canvas.setAttribute("aria-label", "time window over the whole run (arrow keys move it, End follows the run)");
    this.canvas.setAttribute("aria-valuemin", "0");
    const caption = document.createElement("figcaption");
    caption.className = "plot-caption";
    caption.textContent = "Whole run: forward CM velocity, live changes as ticks; shaded, the window the time plots show. Click or drag to move it; drag to the end to follow the run.";
    this.box.append(this.canvas, caption);
    this.trace = document.createElement("canvas");
    this.drawnKey = "";
    this.traceKey = "";
    this.traceAt = 0;
    this.pending = false;  // a change of the trace waits to be drawn
    this.span = null;     // [t0, t1] the overview spans, s
    this.window = null;   // [min, max] the window marked, s
    this.box.overviewHook = () => ({ span: this.span, window: this.window, width: this.canvas.clientWidth });
    const timeAt = (clientX) => {
      const r = this.canvas.getBoundingClientRect();
      const [t0, t1] = this.span ?? [0, 1];
      return t0 + (t1 - t0) * Math.min(Math.max((clientX - r.left) / Math.max(r.width, 1), 0), 1);
    };
    this.canvas.addEventListener("pointerdown", (e) => {
      if (e.button !== 0) return;
      e.preventDefault();
      this.canvas.setPointerCapture(e.pointerId);
      this.canvas.focus();
      this.plots.moveWindowTo(timeAt(e.clientX));
      const move = (m) => this.plots.moveWindowTo(timeAt(m.clientX));
      const up = () => { this.canvas.removeEventListener("pointermove", move); this.canvas.removeEventListener("pointerup", up); this.canvas.removeEventListener("pointercancel", up); };
      this.canvas.addEventListener("pointermove", move);
      this.canvas.addEventListener("pointerup", up);
      this.canvas.addEventListener("pointercancel", up);
    });
    this.canvas.addEventListener("keydown", (e) => {
      if (!this.window) return;
      const centre = (this.window[0] + this.window[1]) / 2;
      const moves = { ArrowLeft: centre - 1, ArrowRight: centre + 1, Home: this.span?.[0] ?? 0, End: Infinity };
      if (!(e.key in moves)) return;
      e.preventDefault();
      this.plots.moveWindowTo(moves[e.key]);
    });
  }

  clear() { this.traceKey = ""; this.drawnKey = ""; this.span = null; this.pending = true; }

  /** Draws what changed; `x`: the velocity plot's x scale (its window). */
  render(now, x) {
    const plots = this.plots, cols = plots.velocity.cols, n = plots.velocity.length;
    const ratio = devicePixelRatio || 1;
    const cssWidth = Math.max(100, Math.floor(this.canvas.clientWidth || this.box.clientWidth));
    const W = Math.round(cssWidth * ratio), H = Math.round(OVERVIEW_HEIGHT_PX * ratio);
    const t0 = n ? cols[0][0] : 0, t1 = Math.max(n ? cols[0][n - 1] : 0, t0 + 1);
    const sized = this.canvas.width === W && this.canvas.height === H;
    if (!sized) {
      this.canvas.width = W; this.canvas.height = H;
      this.trace.width = W; this.trace.height = H;
      this.traceKey = "";
    }
    const traceKey = `${W},${n},${t0},${plots.marks.length},${plots.version}`;
    // a trace put off is drawn at a later animation frame, even if nothing else changes
    this.pending = traceKey !== this.traceKey;
    if (this.pending && (!this.traceKey || now - this.traceAt >= OVERVIEW_TRACE_MS)) {
      this.drawTrace(W, H, t0, t1);
      this.traceKey = traceKey;
      this.traceAt = now;
      this.drawnKey = "";
      this.pending = false;
    }
    const [s0, s1] = this.span ?? [t0, t1];
    const px = (t) => ((t - s0) / (s1 - s0)) * W;
    const min = Number.isFinite(x?.min) ? x.min : s0, max = Number.isFinite(x?.max) ? x.max : s1;
    const cursor = plots.cursorTime;
    const key = `${this.traceKey},${Math.round(px(min))},${Math.round(px(max))},${cursor == null ? "" : Math.round(px(cursor))}`;
    if (key === this.drawnKey) return;
    this.drawnKey = key;
    this.window = [min, max];
    const ctx = this.canvas.getContext("2d");
    ctx.clearRect(0, 0, W, H);
    ctx.drawImage(this.trace, 0, 0);
    const a = Math.max(0, px(min)), b = Math.min(W, px(max));
    ctx.fillStyle = "rgba(38, 70, 83, 0.16)";
    ctx.fillRect(a, 0, Math.max(b - a, 2 * ratio), H);
    ctx.strokeStyle = "#264653";
    ctx.lineWidth = ratio;
    ctx.strokeRect(a + 0.5 * ratio, 0.5 * ratio, Math.max(b - a, 2 * ratio) - ratio, H - ratio);
    if (cursor != null) {
      ctx.fillStyle = "#d62828";
      ctx.fillRect(px(cursor) - 0.5 * ratio, 0, ratio, H);
    }
    this.canvas.setAttribute("aria-valuemax", s1.toFixed(1));
    this.canvas.setAttribute("aria-valuenow", ((min + max) / 2).toFixed(1));
    this.canvas.setAttribute("aria-valuetext", `${min.toFixed(1)} to ${max.toFixed(1)} s of ${s0.toFixed(1)} to ${s1.toFixed(1)} s`);
  }

  /** The velocity trace as one min-max bar per pixel column, and the live changes as ticks. */
  drawTrace(W, H, t0, t1) {
    this.span = [t0, t1];
    const ctx = this.trace.getContext("2d");
    ctx.clearRect(0, 0, W, H);
    ctx.fillStyle = "#f6f8fa";
    ctx.fillRect(0, 0, W, H);
    const cols = this.plots.velocity.cols, n = this.plots.velocity.length;
    if (n) {
      const ts = cols[0], vx = cols[1];
      const lo = new Float64Array(W).fill(Infinity), hi = new Float64Array(W).fill(-Infinity);
      let vmin = Infinity, vmax = -Infinity;
      const scale = W / (t1 - t0);
      for (let i = 0; i < n; i++) {
        const c = Math.min(W - 1, Math.floor((ts[i] - t0) * scale)), v = vx[i];
        if (v < lo[c]) lo[c] = v;
        if (v > hi[c]) hi[c] = v;
        if (v < vmin) vmin = v;
        if (v > vmax) vmax = v;
      }
      const pad = Math.max(0.1, (vmax - vmin) * 0.08);
      const y = (v) => H - ((v - vmin + pad) / (vmax - vmin + 2 * pad)) * H;
      ctx.fillStyle = "#1f77b4";
      for (let c = 0; c < W; c++) {
        if (lo[c] > hi[c]) continue;
        const top = y(hi[c]);
        ctx.fillRect(c, top, 1, Math.max(1, y(lo[c]) - top));
      }
    }
    ctx.fillStyle = "#e76f51";
    for (const m of this.plots.marks) {
      const c = ((m.t - t0) / (t1 - t0)) * W;
      if (c >= 0 && c <= W) ctx.fillRect(c - 1, 0, 2, H / 3);
    }
  }
}
