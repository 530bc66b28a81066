// The access token of a server started with `--token`. The page takes it from its address
// (`?token=…`: kept in this tab's sessionStorage, then removed from the address bar so it is not
// bookmarked or shared) or from this tab's storage, or asks for it with a small form when the
// server refuses the page. The WebSocket offers it as the subprotocol `bearer.<token>` next to
// `biped.v1` (the one the server selects); downloads carry it as `?token=`.
import { h } from "./dom.js";

const STORAGE_KEY = "biped.accessToken";
// a subprotocol must be an HTTP token (RFC 9110 tchar); any other token travels in the query
const SUBPROTOCOL_SAFE = /^[!#$%&'*+\-.^_`|~0-9A-Za-z]+$/;
const HEADER_SAFE = /^[\x21-\x7e]+$/;
const PROBE_TIMEOUT_MS = 3000;

let token = "";

/** Reads the token from the page's address (removing it there, other parameters kept) or from this tab's storage. */
export function loadToken() {
  const url = new URL(location.href);
  if (url.searchParams.has("token")) {
    const fromAddress = url.searchParams.get("token").trim();
    url.searchParams.delete("token");
    history.replaceState(history.state, "", url);
    if (fromAddress) setToken(fromAddress);
  }
  if (!token) {
    try { token = sessionStorage.getItem(STORAGE_KEY) || ""; } catch { token = ""; }
  }
  return token;
}

/** Holds `value` as the token (and keeps it for this tab when storage is allowed). */
export function setToken(value) {
  token = value;
  try { sessionStorage.setItem(STORAGE_KEY, value); } catch { /* kept for this page only */ }
}

export function hasToken() { return token !== ""; }

/** `path` with `token=` added to its query when a token is held; unchanged otherwise. */
export function withToken(path) {
  if (!token) return path;
  return `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}`;
}

/** Where the WebSocket connects and the subprotocols it offers (none without a token). */
export function socketAddress(url) {
  if (!token) return { url, protocols: [] };
  if (SUBPROTOCOL_SAFE.test(token)) return { url, protocols: ["biped.v1", `bearer.${token}`] };
  return { url: withToken(url), protocols: [] };
}

/**
 * Whether the server refuses the page for want of a valid token. A browser does not tell why a
 * WebSocket failed to open, so /metrics, which needs the same token as /ws, is asked: 401 means
 * the token (or its absence) is the cause; any other answer, or none, means something else.
 */
export async function tokenRefused() {
  const byHeader = hasToken() && HEADER_SAFE.test(token);
  try {
    const response = await fetch(byHeader ? "/metrics" : withToken("/metrics"), {
      headers: byHeader ? { Authorization: `Bearer ${token}` } : {},
      cache: "no-store",
      signal: AbortSignal.timeout(PROBE_TIMEOUT_MS),
    });
    response.body?.cancel().catch(() => {});
    return response.status === 401;
  } catch {
    return false;
  }
}

/** The form in the connection area that asks for the token; `onToken` gets what was entered. */
export class TokenForm {
  constructor(onToken) {
    this.message = h("p", { id: "token-message", class: "token-message", role: "alert" });
    this.input = h("input", { id: "access-token", type: "password", name: "token", required: true,
                              autocomplete: "current-password", spellcheck: "false" });
    this.element = h("form", {
      id: "token-form", class: "token-form", hidden: true, "aria-labelledby": "token-message",
      onsubmit: (event) => {
        event.preventDefault();
        const entered = this.input.value.trim();
        if (entered) onToken(entered);
      },
    }, this.message, h("label", { for: "access-token" }, "Access token"), this.input,
       h("button", { type: "submit", class: "primary" }, "Connect"));
  }

  /** `refused`: a token was presented and the server did not accept it. */
  show(refused) {
    this.message.textContent = refused
      ? "This server needs an access token: the token was refused."
      : "This server needs an access token.";
    this.input.value = "";
    this.element.hidden = false;
    this.input.focus();
  }

  hide() { this.element.hidden = true; }
}
