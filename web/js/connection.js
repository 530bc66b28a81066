// One WebSocket to biped-server's /ws, JSON text frames (proto3 JSON mapping).
//
// Requests carry a requestId and resolve with the reply's body (or reject with the server's
// error). Stream messages (frames, events) and connection changes go to the callbacks the
// owner gives. When the socket closes, the connection retries with a growing delay (capped)
// until the server is back; the owner is told on every state change and re-subscribes.

export class ServerError extends Error {
  constructor(error) {
    super(error.message || error.code || "server error");
    this.code = error.code || "";
    this.field = error.field || "";
  }
}

export class Connection {
  /**
   * @param {string} url ws:// URL of the server's /ws
   * @param {{onState: (state: string, detail: string) => void,
   *          onOpen: () => void,
   *          onStream: (message: object) => void}} handlers
   */
  constructor(url, handlers) {
    this.url = url;
    this.handlers = handlers;
    this.pending = new Map();
    this.nextId = 1;
    this.retryDelayMs = 250;
    this.socket = null;
    this.state = "connecting";
    this.open();
  }

  open() {
    this.setState(this.state === "connected" ? "reconnecting" : this.state, "");
    const socket = new WebSocket(this.url);
    socket.binaryType = "arraybuffer";
    this.socket = socket;
    socket.onopen = () => {
      this.retryDelayMs = 250;
      this.setState("connected", "");
      this.handlers.onOpen();
    };
    socket.onmessage = (event) => this.receive(event.data);
    socket.onclose = (event) => {
      if (this.socket !== socket) return;
      this.socket = null;
      for (const { reject } of this.pending.values()) reject(new ServerError({ code: "disconnected", message: "connection to the server lost" }));
      this.pending.clear();
      const why = event.reason ? `server closed the connection: ${event.reason}` : "no connection to the server";
      this.setState("reconnecting", `${why}; retrying in ${(this.retryDelayMs / 1000).toFixed(1)} s`);
      setTimeout(() => this.open(), this.retryDelayMs);
      this.retryDelayMs = Math.min(this.retryDelayMs * 2, 2000);
    };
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
