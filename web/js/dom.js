// Tiny DOM helpers shared by the viewer's modules.

/** h("div", {class: "x", onclick: f}, child, "text") */
export function h(tag, attributes = {}, ...children) {
  const element = document.createElement(tag);
  for (const [key, value] of Object.entries(attributes)) {
    if (value == null || value === false) continue;
    if (key.startsWith("on")) element.addEventListener(key.slice(2), value);
    else if (key === "dataset") Object.assign(element.dataset, value);
    else element.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child == null || child === false) continue;
    element.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return element;
}

/** Sets an element's text or attribute only when it changes: a write of the same value still costs a repaint. */
export function setText(element, text) { if (element.textContent !== text) element.textContent = text; }
export function setProperty(element, key, value) { if (element[key] !== value) element[key] = value; }

const statusNames = {
  RUN_STATUS_RUNNING: "running", RUN_STATUS_PAUSED: "paused", RUN_STATUS_FINISHED: "finished",
  RUN_STATUS_FALLEN: "fallen", RUN_STATUS_STOPPED: "stopped", RUN_STATUS_INTERRUPTED: "interrupted",
};
export function statusName(status) { return statusNames[status] || "unknown"; }

export function pacingName(run) {
  if (run.pacing === "PACING_AS_FAST_AS_POSSIBLE") return "as fast as possible";
  if (run.pacing === "PACING_MULTIPLE") return `×${run.speed}`;
  return "real time";
}

/** The parameter's range as the server states it, e.g. "(0, 20000] N". */
export function rangeText(param) {
  if (param.isChoice) return (param.choices || []).join(" | ");
  const lo = param.min ?? 0, hi = Number(param.max) === Infinity ? "inf" : param.max ?? 0;
  // a unitless quantity ("1" in the server's list) shows no unit
  return `${param.minExclusive ? "(" : "["}${lo}, ${hi}]${param.unit && param.unit !== "1" ? ` ${param.unit}` : ""}`;
}

export function fixed(v, digits) { return typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : "–"; }
