// Draws one frame of the runner on a canvas: the ground (flat, or the run's profile) with
// distance marks, torso, both legs and feet, the whole-body CM, and the ground reaction force as
// an arrow at the stance foot; a sliding stance foot is ringed, with its direction.
// World frame: x forward, z up, metres. The camera follows the CM horizontally and the ground
// under it vertically.
//
// Angles follow docs/model.md: the torso pitch is from the upward vertical and counter-clockwise
// positive (positive leans back); a leg angle is from the downward vertical, positive with the
// foot ahead of the hip.

const TORSO_LENGTH = 0.68;   // drawn torso, m: twice the hip-to-torso-CM distance (hello's model; Table I's here)
const VIEW_WIDTH = 3.2;      // metres of ground visible across the canvas
const GRF_SCALE = 0.4 / 1000; // m of arrow per N
const GRF_OFFSET_PX = 10;     // the GRF arrow is drawn this far beside the stance leg
export const CM_COLOUR = [230, 57, 70];  // the CM marker's fill, checked by the browser tests

const colours = {
  sky: "#f7f9fc", ground: "#5b6470", mark: "#8a94a3", label: "#4a5361",
  torso: "#2d3e50", leg: ["#1f77b4", "#ff7f0e"], foot: "#111", grf: "#2a9d8f", slip: "#d62828",
  earth: "#e4e7ec",
  cm: `rgb(${CM_COLOUR.join(",")})`,
};

export class Figure {
  /** @param {{torsoLength?: number}} options the drawn torso's length, m (twice the server's hip-to-torso-CM distance) */
  constructor(canvas, { torsoLength } = {}) {
    this.canvas = canvas;
    this.torsoLength = torsoLength || TORSO_LENGTH;
    this.context = canvas.getContext("2d");
    this.cameraX = null;
    this.cameraZ = 0;
    /** The ground's vertices [{x, z}] (empty: flat at z = 0), from the run's info. */
    this.terrain = [];
    /** What was drawn last, in world and canvas pixels (read by the tests and by tooltips). */
    this.drawn = null;
  }

  /** @param {{x?: number, z?: number}[]} vertices the run's ground profile (RunInfo.terrain) */
  setTerrain(vertices) {
    this.terrain = (vertices || []).map((v) => ({ x: v.x ?? 0, z: v.z ?? 0 }));
  }

  /** Ground height at x, m: the profile's, flat beyond its ends (docs/model.md#terrain). */
  groundAt(x) {
    const v = this.terrain;
    if (v.length === 0) return 0;
    if (x < v[0].x) return v[0].z;
    let lo = 0, hi = v.length - 1;
    if (x >= v[hi].x) return v[hi].z;
    while (hi - lo > 1) {  // the last vertex at or before x
      const mid = (lo + hi) >> 1;
      if (v[mid].x <= x) lo = mid; else hi = mid;
    }
    const a = v[lo], b = v[lo + 1];
    return b.x > a.x ? a.z + ((b.z - a.z) * (x - a.x)) / (b.x - a.x) : b.z;
  }

  resize() {
    const ratio = window.devicePixelRatio || 1;
    const { clientWidth: w, clientHeight: h } = this.canvas;
    if (this.canvas.width !== Math.round(w * ratio) || this.canvas.height !== Math.round(h * ratio)) {
      this.canvas.width = Math.round(w * ratio);
      this.canvas.height = Math.round(h * ratio);
    }
    return ratio;
  }

  draw(frame) {
    const ratio = this.resize();
    const ctx = this.context;
    const width = this.canvas.width / ratio, height = this.canvas.height / ratio;
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.fillStyle = colours.sky;
    ctx.fillRect(0, 0, width, height);
    if (!frame) { this.drawn = null; return; }

    const cm = vec(frame.cm), hip = vec(frame.hip);
    this.cameraX = cm.x;
    this.cameraZ = this.groundAt(cm.x);
    const groundY = height - Math.max(28, height * 0.14);
    const scale = Math.min(width / VIEW_WIDTH, (groundY - 8) / 1.7);  // px per m; 1.7 m of height fits
    const halfView = width / scale / 2;
    const toPx = (p) => ({ x: width / 2 + (p.x - this.cameraX) * scale, y: groundY - (p.z - this.cameraZ) * scale });

    // the ground: a line at z = 0, or the profile's polyline over the view with earth below
    const left = this.cameraX - halfView, right = this.cameraX + halfView;
    const outline = [{ x: left, z: this.groundAt(left) }];
    for (const v of this.terrain) if (v.x > left && v.x < right) outline.push(v);
    outline.push({ x: right, z: this.groundAt(right) });
    ctx.fillStyle = colours.earth;
    ctx.beginPath();
    outline.forEach((p, i) => { const q = toPx(p); if (i === 0) ctx.moveTo(q.x, q.y); else ctx.lineTo(q.x, q.y); });
    ctx.lineTo(width, height);
    ctx.lineTo(0, height);
    ctx.closePath();
    ctx.fill();
    ctx.strokeStyle = colours.ground;
    ctx.lineWidth = 2;
    ctx.beginPath();
    outline.forEach((p, i) => { const q = toPx(p); if (i === 0) ctx.moveTo(q.x, q.y); else ctx.lineTo(q.x, q.y); });
    ctx.stroke();
    // distance marks every 0.5 m on the ground, labelled every metre
    ctx.fillStyle = colours.label;
    ctx.font = "11px system-ui, sans-serif";
    ctx.textAlign = "center";
    for (let m = Math.floor(left * 2) / 2; m <= right; m += 0.5) {
      const at = toPx({ x: m, z: this.groundAt(m) });
      const whole = Math.abs(m - Math.round(m)) < 1e-9;
      ctx.strokeStyle = colours.mark;
      ctx.lineWidth = 1;
      line(ctx, at, { x: at.x, y: at.y + (whole ? 9 : 5) });
      if (whole) ctx.fillText(`${Math.round(m)} m`, at.x, at.y + 21);
    }

    // legs (the stance leg drawn last, on top) and feet; an articulated leg (the frame has its
    // knees) bends at its knee: thigh hip to knee, shank knee to foot
    const legs = [0, 1].map((i) => {
      const angle = frame.legAngle?.[i] ?? 0, length = frame.legLength?.[i] ?? 0;
      const knee = frame.knee?.length === 2 ? vec(frame.knee[i]) : null;
      return { i, knee, foot: { x: hip.x + length * Math.sin(angle), z: hip.z - length * Math.cos(angle) } };
    });
    const stanceLeg = frame.phase === "PHASE_STANCE" ? (frame.stanceLeg ?? 0) : -1;
    legs.sort((a, b) => (a.i === stanceLeg) - (b.i === stanceLeg));
    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    const kneesPx = [null, null];
    for (const { i, knee, foot } of legs) {
      ctx.strokeStyle = colours.leg[i];
      ctx.lineWidth = 7;
      if (knee) {
        const k = toPx(knee);
        ctx.beginPath();
        const h = toPx(hip), f = toPx(foot);
        ctx.moveTo(h.x, h.y); ctx.lineTo(k.x, k.y); ctx.lineTo(f.x, f.y);
        ctx.stroke();
        ctx.fillStyle = colours.leg[i];
        dot(ctx, k, 5);
        kneesPx[i] = k;
      } else {
        line(ctx, toPx(hip), toPx(foot));
      }
      ctx.fillStyle = colours.foot;
      dot(ctx, toPx(foot), 4.5);
    }

    // torso from the hip along its pitch
    const pitch = frame.pitch ?? 0;
    const head = { x: hip.x - this.torsoLength * Math.sin(pitch), z: hip.z + this.torsoLength * Math.cos(pitch) };
    ctx.strokeStyle = colours.torso;
    ctx.lineWidth = 14;
    line(ctx, toPx(hip), toPx(head));
    ctx.fillStyle = colours.torso;
    dot(ctx, toPx(hip), 6);

    // whole-body CM: the usual quartered disc
    const c = toPx(cm);
    ctx.fillStyle = colours.cm;
    dot(ctx, c, 7);
    ctx.fillStyle = "#fff";
    ctx.beginPath(); ctx.moveTo(c.x, c.y); ctx.arc(c.x, c.y, 7, 0, Math.PI / 2); ctx.closePath(); ctx.fill();
    ctx.beginPath(); ctx.moveTo(c.x, c.y); ctx.arc(c.x, c.y, 7, Math.PI, Math.PI * 1.5); ctx.closePath(); ctx.fill();
    ctx.strokeStyle = colours.cm; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.arc(c.x, c.y, 7, 0, 2 * Math.PI); ctx.stroke();

    ctx.fillStyle = colours.label;
    ctx.textAlign = "left";
    ctx.fillText(`t = ${frame.simTime.toFixed(2)} s   x = ${cm.x.toFixed(2)} m   vx = ${vec(frame.cmVelocity).x.toFixed(2)} m/s`, 8, 16);

    // ground reaction force at the stance foot, scaled to its magnitude; drawn last, on top,
    // and set off the stance leg sideways (the force runs nearly along the leg), with a halo
    let grfPx = null, slipPx = null;
    if (stanceLeg >= 0 && frame.slide) {
      // a sliding stance foot: a ring and an arrow along the slide
      const at = toPx({ x: frame.stanceFoot?.x ?? 0, z: frame.stanceFoot?.z ?? 0 });
      ctx.strokeStyle = ctx.fillStyle = colours.slip;
      ctx.lineWidth = 2.5;
      ctx.beginPath(); ctx.arc(at.x, at.y, 10, 0, 2 * Math.PI); ctx.stroke();
      arrow(ctx, { x: at.x, y: at.y + 16 }, { x: at.x + 22 * Math.sign(frame.slide), y: at.y + 16 }, 7);
      ctx.textAlign = "center";
      ctx.font = "11px system-ui, sans-serif";
      ctx.fillText("slipping", at.x, at.y + 32);
      slipPx = { at, direction: Math.sign(frame.slide) };
    }
    if (stanceLeg >= 0) {
      const foot = { x: frame.stanceFoot?.x ?? 0, z: frame.stanceFoot?.z ?? 0 };
      const grf = vec(frame.grf);
      const tip = { x: foot.x + grf.x * GRF_SCALE, z: foot.z + grf.z * GRF_SCALE };
      const from = toPx(foot), to = toPx(tip);
      const len = Math.hypot(to.x - from.x, to.y - from.y) || 1;
      const off = { x: ((to.y - from.y) / len) * GRF_OFFSET_PX, y: (-(to.x - from.x) / len) * GRF_OFFSET_PX };
      const a = { x: from.x + off.x, y: from.y + off.y }, b = { x: to.x + off.x, y: to.y + off.y };
      ctx.strokeStyle = ctx.fillStyle = "#fff";
      ctx.lineWidth = 6;
      arrow(ctx, a, b, 12);
      ctx.strokeStyle = ctx.fillStyle = colours.grf;
      ctx.lineWidth = 3;
      arrow(ctx, a, b);
      ctx.textAlign = "left";
      ctx.font = "11px system-ui, sans-serif";
      ctx.fillText(`GRF ${Math.hypot(grf.x, grf.z).toFixed(0)} N`, b.x + 8, b.y + 4);
      // the force's point of application and tip; the arrow is drawn `offset` px beside them
      grfPx = { from, to, newtonsPerPx: 1 / (GRF_SCALE * scale), offset: off };
    }

    this.drawn = { simTime: frame.simTime, seq: frame.seq ?? 0, cm, cmPx: c, scale, groundY, grfPx,
                   slipPx, cameraZ: this.cameraZ, terrainVertices: this.terrain.length,
                   kneesPx: kneesPx[0] && kneesPx[1] ? kneesPx : null,
                   groundPx: toPx({ x: cm.x, z: this.cameraZ }),
                   cssWidth: width, cssHeight: height };
  }
}

function vec(v) { return { x: v?.x ?? 0, z: v?.z ?? 0 }; }
function line(ctx, a, b) { ctx.beginPath(); ctx.moveTo(a.x, a.y); ctx.lineTo(b.x, b.y); ctx.stroke(); }
function dot(ctx, p, r) { ctx.beginPath(); ctx.arc(p.x, p.y, r, 0, 2 * Math.PI); ctx.fill(); }
function arrow(ctx, from, to, size = 9) {
  line(ctx, from, to);
  const angle = Math.atan2(to.y - from.y, to.x - from.x);
  ctx.beginPath();
  ctx.moveTo(to.x, to.y);
  ctx.lineTo(to.x - size * Math.cos(angle - 0.4), to.y - size * Math.sin(angle - 0.4));
  ctx.lineTo(to.x - size * Math.cos(angle + 0.4), to.y - size * Math.sin(angle + 0.4));
  ctx.closePath();
  ctx.fill();
}
