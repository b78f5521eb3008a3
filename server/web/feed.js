// The building's live feed over WebSocket (the token as a
// `bearer.<token>` subprotocol entry, so it is in no URL), reconnecting by
// itself with a growing pause.

const MIN_PAUSE_MS = 500;
/**
 * Each user's fixes at most this many times a second (the server keeps the
 * newest): enough for a map, and 1,000 wearers at 15 Hz cost the page
 * 4,000 fixes a second instead of 15,000, in four `fixes` messages.
 */
export const MAX_HZ = 4;
const MAX_PAUSE_MS = 8000;

/**
 * Follows `building`'s feed. `on.message(msg, parseMs)` for each message,
 * `on.status(state, text)` when the connection changes (`live`,
 * `down`), `on.closed(code, reason)` when the server closed it (before any
 * reconnect; return false to stop reconnecting), `on.open()` after each
 * (re)connection.
 */
export class Feed {
  constructor(building, token, on) {
    this.building = building;
    this.token = token;
    this.on = on;
    this.pause = MIN_PAUSE_MS;
    this.stopped = false;
    this.timer = null;
    this.socket = null;
    this.connects = 0;
  }

  start() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const url = `${scheme}://${location.host}/v1/buildings/${encodeURIComponent(this.building)}/feed?max_hz=${MAX_HZ}&batch=true`;
    const ws = new WebSocket(url, ["retroloc.v1", `bearer.${this.token}`]);
    this.socket = ws;
    ws.onopen = () => {
      this.pause = MIN_PAUSE_MS;
      this.connects += 1;
      this.on.status("live", "live");
      this.on.open();
    };
    ws.onmessage = (ev) => {
      const t = performance.now();
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return; // Not JSON: nothing the map can use.
      }
      this.on.message(msg, performance.now() - t);
    };
    ws.onclose = async (ev) => {
      if (this.socket !== ws || this.stopped) return;
      this.socket = null;
      const goOn = await this.on.closed(ev.code, ev.reason);
      if (!goOn || this.stopped) return;
      const wait = this.pause;
      this.pause = Math.min(this.pause * 2, MAX_PAUSE_MS);
      this.on.status("down", `disconnected — reconnecting in ${(wait / 1000).toFixed(1)} s`);
      this.timer = setTimeout(() => this.start(), wait);
    };
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.socket) this.socket.close(1000, "closed by the page");
    this.socket = null;
  }
}
