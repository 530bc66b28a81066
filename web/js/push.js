// Pushing the runner: a push on the torso at its CM (the server's `push` request: a force for a
// duration from the run's next tick, acknowledged with the simulated times it starts and ends).
// Two buttons push forward and backward with the impulse and duration in the fields; dragging on
// the drawing pushes along the drag (right is forward, up is up), 10 N per pixel for the
// duration, as a mouse perturbs a body in a physics viewer.
import { h } from "./dom.js";

/** Newtons per pixel of a drag on the drawing. */
export const NEWTONS_PER_PIXEL = 10;
/** The largest force a push may have, N (the parameters' range). */
export const MAX_FORCE = 5000;
/** A drag shorter than this (px) is a click, not a push. */
const MIN_DRAG_PX = 8;

export class PushControl {
  /**
   * @param {(fx: number, fz: number, duration: number) => Promise<object>} send makes the request
   * @param {HTMLCanvasElement} canvas the drawing, on which a drag pushes
   * @param {() => boolean} live whether the run can be pushed now (running or paused, steerable)
   */
  constructor(send, canvas, live) {
    this.send = send;
    this.live = live;
    this.impulse = h("input", { type: "number", name: "push-impulse", min: 0.1, max: 500, step: 0.1, value: 20,
                                "aria-label": "push impulse, N s" });
    this.duration = h("input", { type: "number", name: "push-duration", min: 0.001, max: 10, step: 0.001, value: 0.1,
                                 "aria-label": "push duration, s" });
    this.note = h("span", { class: "field-note push-note", role: "status", "aria-live": "polite", "data-push-note": "" });
    this.element = h("details", { class: "steer-group push", open: true },
      h("summary", {}, "Push"),
      h("p", { class: "hint" }, "a force on the torso at its centre of mass; or drag on the drawing: ",
        `${NEWTONS_PER_PIXEL} N per pixel along the drag, for the duration`),
      h("div", { class: "push-row" },
        h("label", {}, "impulse ", this.impulse, h("span", { class: "unit" }, "N s")),
        h("label", {}, "for ", this.duration, h("span", { class: "unit" }, "s")),
        h("button", { type: "button", "data-action": "push-forward", onclick: () => this.button(1) }, "Push forward"),
        h("button", { type: "button", "data-action": "push-backward", onclick: () => this.button(-1) }, "Push backward")),
      this.note);
    this.dragFrom = null;
    canvas.addEventListener("pointerdown", (e) => {
      if (!this.live() || e.button !== 0) return;
      this.dragFrom = { x: e.clientX, y: e.clientY };
      canvas.setPointerCapture?.(e.pointerId);
    });
    canvas.addEventListener("pointerup", (e) => {
      const from = this.dragFrom;
      this.dragFrom = null;
      if (!from || !this.live()) return;
      const dx = e.clientX - from.x, dz = from.y - e.clientY;
      if (Math.hypot(dx, dz) < MIN_DRAG_PX) return;
      let fx = dx * NEWTONS_PER_PIXEL, fz = dz * NEWTONS_PER_PIXEL;
      const scale = Math.max(Math.abs(fx), Math.abs(fz)) / MAX_FORCE;
      if (scale > 1) { fx /= scale; fz /= scale; }
      this.push(Math.round(fx), Math.round(fz), this.seconds());
    });
    canvas.addEventListener("pointercancel", () => { this.dragFrom = null; });
  }

  seconds() { return Number(this.duration.value); }

  button(direction) {
    const impulse = Number(this.impulse.value), duration = this.seconds();
    if (!(impulse > 0) || !(duration > 0)) { this.say("enter an impulse and a duration above 0", true); return; }
    this.push(direction * impulse / duration, 0, duration);
  }

  async push(fx, fz, duration) {
    try {
      const reply = await this.send(fx, fz, duration);
      const start = reply.startSimTime ?? 0, end = reply.endSimTime ?? 0;
      const impulse = Math.hypot(fx, fz) * (end - start);
      this.say(`pushed (${fx.toFixed(0)}, ${fz.toFixed(0)}) N from t = ${start.toFixed(3)} to ${end.toFixed(3)} s: ${impulse.toFixed(1)} N s`);
    } catch (error) {
      this.say(`push refused${error.field ? ` (${error.field})` : ""}: ${error.message}`, true);
    }
  }

  say(text, refused = false) {
    this.note.textContent = text;
    this.element.classList.toggle("refused", refused);
    this.element.classList.toggle("accepted", !refused);
  }
}
