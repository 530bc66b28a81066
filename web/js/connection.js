// One WebSocket to biped-server's /ws, JSON text frames (proto3 JSON mapping).
//
// Requests carry a requestId and resolve with the reply's body (or reject with the server's
// error). Stream messages (frames, events) and connection changes go to the callbacks the
// owner gives. When the socket closes, the connection retries with a growing delay (capped)
// until the server is back; the owner is told on every state change and re-subscribes. A socket
// that never opened may have been refused for its access token: the owner is asked, and if so
// the connection waits in the state "token needed" until reconnect() (a browser does not expose
// the HTTP status of a failed WebSocket handshake, so only the owner can find out).

export class ServerError extends Error {
  constructor(error) {
    super(error.message || error.code || "server error");
    this.code = error.code || "";
    this.field = error.field || "";
  }
}

export class Connection {
  /**
   * @param {() => {url: string, protocols: string[]}} address the server's /ws (ws:// URL) and the
   *   subprotocols to offer, asked again before every attempt
   * @param {{onState: (state: string, detail: string) => void,
   *          onOpen: () => void,
   *          onStream: (message: object) => void,
   *          tokenRefused?: () => Promise<boolean>}} handlers
   */
  constructor(address, handlers) {
    this.address = address;
    this.handlers = handlers;
    this.pending = new Map();
    this.nextId = 1;
    this.retryDelayMs = 250;
    this.socket = null;
    this.retryTimer = null;
    this.attempt = 0;  // counts open() calls: an older attempt's late callbacks see it moved on
    this.state = "connecting";
    this.open();
  }

  open() {
    this.setState(this.state === "connected" ? "reconnecting" : this.state, "");
    const { url, protocols } = this.address();
    const socket = new WebSocket(url, protocols);
    socket.binaryType = "arraybuffer";
    this.socket = socket;
    const attempt = ++this.attempt;
    let opened = false;
    socket.onopen = () => {
      opened = true;
      this.retryDelayMs = 250;
      this.setState("connected", "");
      this.handlers.onOpen();
    };
    socket.onmessage = (event) => this.receive(event.data);
    socket.onclose = async (event) => {
      if (this.socket !== socket) return;
      this.socket = null;
      this.rejectPending();
      const refused = !opened && this.handlers.tokenRefused ? await this.handlers.tokenRefused() : false;
      if (attempt !== this.attempt) return;  // reconnect() was called meanwhile
      if (refused) {
        this.setState("token needed", "");
        return;
      }
      const why = event.reason ? `server closed the connection: ${event.reason}` : "no connection to the server";
      this.setState("reconnecting", `${why}; retrying in ${(this.retryDelayMs / 1000).toFixed(1)} s`);
      this.retryTimer = setTimeout(() => { this.retryTimer = null; this.open(); }, this.retryDelayMs);
      this.retryDelayMs = Math.min(this.retryDelayMs * 2, 2000);
    };
  }

  /** Connects again now (e.g. with a new access token), dropping any socket or pending retry. */
  reconnect() {
    clearTimeout(this.retryTimer);
    this.retryTimer = null;
    const old = this.socket;
    this.socket = null;
    old?.close();
    this.rejectPending();
    this.retryDelayMs = 250;
    this.setState("connecting", "");
    this.open();
  }

  rejectPending() {
    for (const { reject } of this.pending.values()) reject(new ServerError({ code: "disconnected", message: "connection to the server lost" }));
    this.pending.clear();
  }

  setState(state, detail) {
    this.state = state;
    this.handlers.onState(state, detail);
  }

  /** Sends one request body, e.g. request("getRun", {runId: "r1"}); resolves with the reply body. */
  request(type, body = {}) {
    if (!this.socket || this.socket.readyState !== WebSocket.OPEN) {
      return Promise.reject(new ServerError({ code: "disconnected", message: "not connected to the server" }));
    }
    const requestId = String(this.nextId++);
    this.socket.send(JSON.stringify({ requestId, [type]: body }));
    return new Promise((resolve, reject) => this.pending.set(requestId, { resolve, reject }));
  }

  // the one dispatcher: replies settle their request, errors reject it, streams go to the owner
  receive(data) {
    if (typeof data !== "string") return;  // this viewer asks for JSON only
    const message = JSON.parse(data);
    const waiting = message.requestId ? this.pending.get(message.requestId) : undefined;
    if (waiting) this.pending.delete(message.requestId);
    for (const key of Object.keys(message)) {
      switch (key) {
        case "requestId":
          break;
        case "frame":
        case "event":
        case "analysisProgress":
        case "analysisResult":
          this.handlers.onStream(message);
          break;
        case "error":
          if (waiting) waiting.reject(new ServerError(message.error));
          else this.handlers.onStream(message);
          break;
        default:
          if (waiting) waiting.resolve(message[key]);
      }
    }
  }
}
