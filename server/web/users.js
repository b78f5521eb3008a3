// The users of a building: their last fixes and short trails, and the
// canvas that draws them all once per animation frame (dots, heading
// arrows, accuracy circles, fading trails; stale users grey).
import { headingRad } from "./geometry.js";

/** A user whose last fix is older than this is drawn grey. */
export const STALE_AFTER_MS = 3000;
/** How long a trail is. */
const TRAIL_MS = 6000;
/** Trail points closer in time than this are not kept. */
const TRAIL_STEP_MS = 250;
/** A step longer than this between two kept trail points breaks the trail. */
const JUMP_M = 1.5;
const DOT_PX = 5;
const FRESH = "#1565c0";
const GREY = "#9aa0a6";

/** Every user's last fix and trail. */
export class Users {
  constructor() {
    this.byName = new Map();
  }

  /** Takes a fix (the feed's or `GET …/fixes`'), received at `now` (ms). */
  apply(fix, now) {
    if (!fix.user) return;
    let u = this.byName.get(fix.user);
    if (!u) {
      u = { name: fix.user, trail: [], fix: null, seenAt: 0 };
      this.byName.set(fix.user, u);
    }
    if (u.fix && u.fix.capture_ms > fix.capture_ms) return; // older than what we hold
    u.fix = fix;
    u.seenAt = now;
    if (!fix.position_m || !fix.floor) return;
    const [x, y] = fix.position_m;
    let last = u.trail[u.trail.length - 1];
    // A new floor, or a jump no walker makes (a fix found again far
    // away), starts a new trail.
    if (last && (last.floor !== fix.floor.id || Math.hypot(x - last.x, y - last.y) > JUMP_M)) {
      u.trail.length = 0;
      last = undefined;
    }
    if (!last || now - last.t >= TRAIL_STEP_MS) u.trail.push({ x, y, t: now, floor: fix.floor.id });
    while (u.trail.length && now - u.trail[0].t > TRAIL_MS) u.trail.shift();
  }

  /** The user's floor ID, or null without a fix. */
  static floorOf(u) {
    return u.fix && u.fix.position_m && u.fix.floor ? u.fix.floor.id : null;
  }

  /** The fix is held by the tracker, or it is old. */
  static isStale(u, now) {
    return Boolean(u.fix && u.fix.stale) || now - u.seenAt > STALE_AFTER_MS;
  }
}

/** A canvas over the map that draws the users of one floor. */
export class UsersCanvas {
  constructor(view) {
    this.view = view;
    this.canvas = document.createElement("canvas");
    this.canvas.className = "users-canvas";
    view.map.getContainer().appendChild(this.canvas);
    this.ctx = this.canvas.getContext("2d");
    /** The users drawn last, with their dots' centres in container pixels. */
    this.drawn = [];
  }

  /** Draws the users of `floorId` at time `now`. */
  draw(users, floorId, now) {
    const map = this.view.map;
    const size = map.getSize();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(size.x * dpr);
    const h = Math.round(size.y * dpr);
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
      this.canvas.style.width = `${size.x}px`;
      this.canvas.style.height = `${size.y}px`;
    }
    const ctx = this.ctx;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, size.x, size.y);
    // CRS.Simple is affine: container = origin + s (x, -y).
    const s = this.view.pxPerMetre();
    const o = map.latLngToContainerPoint([0, 0]);
    const X = (x) => o.x + s * x;
    const Y = (y) => o.y - s * y;

    const shown = [];
    for (const u of users.byName.values()) {
      if (Users.floorOf(u) === floorId) shown.push(u);
    }
    // Accuracy circles, one path.
    ctx.beginPath();
    for (const u of shown) {
      const r = (u.fix.accuracy_radius_m || 0) * s;
      if (r < 1) continue;
      const cx = X(u.fix.position_m[0]);
      const cy = Y(u.fix.position_m[1]);
      ctx.moveTo(cx + r, cy);
      ctx.arc(cx, cy, r, 0, 2 * Math.PI);
    }
    ctx.fillStyle = "rgba(21, 101, 192, 0.10)";
    ctx.strokeStyle = "rgba(21, 101, 192, 0.35)";
    ctx.lineWidth = 1;
    ctx.fill();
    ctx.stroke();
    // Trails: segments in four paths by age, older fainter.
    const buckets = [new Path2D(), new Path2D(), new Path2D(), new Path2D()];
    for (const u of shown) {
      const t = u.trail;
      for (let i = 1; i < t.length; i++) {
        const age = now - t[i].t;
        const b = Math.min(3, Math.floor((4 * age) / TRAIL_MS));
        buckets[b].moveTo(X(t[i - 1].x), Y(t[i - 1].y));
        buckets[b].lineTo(X(t[i].x), Y(t[i].y));
      }
      if (t.length) {
        // The newest kept point to the dot itself.
        buckets[0].moveTo(X(t[t.length - 1].x), Y(t[t.length - 1].y));
        buckets[0].lineTo(X(u.fix.position_m[0]), Y(u.fix.position_m[1]));
      }
    }
    ctx.lineWidth = 2;
    ctx.lineCap = "round";
    [0.55, 0.35, 0.2, 0.1].forEach((alpha, b) => {
      ctx.strokeStyle = `rgba(21, 101, 192, ${alpha})`;
      ctx.stroke(buckets[b]);
    });
    // Dots and heading arrows, fresh and stale in their own paths.
    const drawn = [];
    const dots = { fresh: new Path2D(), stale: new Path2D() };
    const arrows = { fresh: new Path2D(), stale: new Path2D() };
    for (const u of shown) {
      const f = u.fix;
      const cx = X(f.position_m[0]);
      const cy = Y(f.position_m[1]);
      const kind = Users.isStale(u, now) ? "stale" : "fresh";
      dots[kind].moveTo(cx + DOT_PX, cy);
      dots[kind].arc(cx, cy, DOT_PX, 0, 2 * Math.PI);
      if (f.rotation_wxyz) {
        const a = headingRad(f.rotation_wxyz);
        const dx = Math.cos(a);
        const dy = -Math.sin(a);
        const tip = DOT_PX + 9;
        arrows[kind].moveTo(cx + dx * tip, cy + dy * tip);
        arrows[kind].lineTo(cx + dx * (DOT_PX + 1) - dy * 4, cy + dy * (DOT_PX + 1) + dx * 4);
        arrows[kind].lineTo(cx + dx * (DOT_PX + 1) + dy * 4, cy + dy * (DOT_PX + 1) - dx * 4);
        arrows[kind].closePath();
      }
      drawn.push({ user: u.name, x: cx, y: cy, stale: kind === "stale" });
    }
    for (const [kind, colour] of [["stale", GREY], ["fresh", FRESH]]) {
      ctx.fillStyle = colour;
      ctx.fill(arrows[kind]);
      ctx.fill(dots[kind]);
      ctx.strokeStyle = "#fff";
      ctx.lineWidth = 1.5;
      ctx.stroke(dots[kind]);
    }
    this.drawn = drawn;
  }
}
