// The web map: sign-in, the building's live map, the side panel. Feed
// messages are queued and applied once per animation frame, and the users
// are drawn on one canvas in the same frame, so a thousand users cost one
// draw a frame, not one per fix.
import { api, ApiError } from "./api.js";
import { Feed } from "./feed.js";
import { MapView } from "./mapview.js";
import { Users, UsersCanvas } from "./users.js";
import { countByFloor, renderFloors, renderUsers, renderZones } from "./panel.js";
import { Inspector } from "./inspect.js";

const TOKEN_KEY = "retroloc.token";
/** The side panel and floor counts are refreshed this often. */
const PANEL_MS = 500;
/** After `skipped`, the current fixes are reloaded at most this often. */
const RESYNC_EVERY_MS = 3000;

const $ = (id) => document.getElementById(id);

/** What the page shows now; also read by the browser tests. */
const page = {
  token: null,
  api: null,
  building: null,
  map: null,
  mapVersion: null,
  floor: null,
  users: new Users(),
  queue: [],
  feed: null,
  view: null,
  canvas: null,
  inspector: null,
  dirty: true,
  skipped: 0,
  resyncedAt: -Infinity,
};

/** Test and debugging hooks (read-only use). */
window.retroloc = {
  fps: 0,
  frames: 0,
  /** Draws of the users' canvas, and the time they took in all (ms). */
  draws: 0,
  drawMs: 0,
  /** Feed messages read, and the time their handling took in all (ms). */
  messages: 0,
  messageMs: 0,
  drawn: [],
  status: "signed out",
  get floor() {
    return page.floor;
  },
  get building() {
    return page.building;
  },
  get mapVersion() {
    return page.mapVersion;
  },
  get skipped() {
    return page.skipped;
  },
  get connects() {
    return page.feed ? page.feed.connects : 0;
  },
  /** A floor point in container pixels, by Leaflet's own projection. */
  project(x, y) {
    const p = page.view.map.latLngToContainerPoint([y, x]);
    return { x: p.x, y: p.y };
  },
  /** The coverage drawn on the map (`GET …/coverage`'s answer), or null. */
  get coverage() {
    return page.view && page.view.coverage ? page.view.coverage.data : null;
  },
    /** Each user's last fix as the page holds it. */
  fixes() {
    return [...page.users.byName.values()].map((u) => u.fix);
  },
};

function setStatus(state, text) {
  const s = $("status");
  s.dataset.state = state;
  s.textContent = text;
  window.retroloc.status = state;
}

function showSignIn(message) {
  $("app").hidden = true;
  $("signin").hidden = false;
  const m = $("signin-message");
  m.hidden = !message;
  m.textContent = message || "";
  window.retroloc.status = message ? "refused" : "signed out";
  $("signin-token").focus();
}

function signOut(message) {
  if (page.feed) page.feed.stop();
  page.feed = null;
  sessionStorage.removeItem(TOKEN_KEY);
  page.token = null;
  showSignIn(message);
}

/** A refused token's message. */
const REFUSED = "This token is not accepted: it is wrong, or it was revoked. Sign in with another.";

async function signIn(token) {
  const client = api(token);
  let me;
  try {
    me = await client.me();
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) return showSignIn(REFUSED);
    return showSignIn(`Cannot sign in: ${e.message}`);
  }
  if (!me.admin && me.role !== "read") {
    return showSignIn(`A "${me.role}" token cannot read positions; sign in with a read token.`);
  }
  sessionStorage.setItem(TOKEN_KEY, token);
  page.token = token;
  page.api = client;
  $("signin").hidden = true;
  $("app").hidden = false;
  if (!page.view) startView();
  const select = $("building");
  select.replaceChildren(
    ...me.buildings.map((b) => {
      const o = document.createElement("option");
      o.value = b.id;
      o.textContent = b.name ? `${b.name} (${b.id})` : b.id;
      return o;
    }),
  );
  if (!me.buildings.length) {
    setStatus("down", "no buildings yet");
    return;
  }
  const wanted = new URLSearchParams(location.search).get("building");
  const first = me.buildings.some((b) => b.id === wanted) ? wanted : me.buildings[0].id;
  select.value = first;
  await openBuilding(first);
}

function startView() {
  page.view = new MapView($("map"), (marker, floor) => page.inspector.showMarker(marker, floor));
  page.canvas = new UsersCanvas(page.view);
  page.view.map.on("move zoom resize viewreset", () => {
    page.dirty = true;
  });
  page.inspector = new Inspector($("inspect"), () => page);
  requestAnimationFrame(frame);
  setInterval(refreshPanel, PANEL_MS);
}

async function loadMap() {
  try {
    const { version, map } = await page.api.map(page.building);
    page.map = map;
    page.mapVersion = version;
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) {
      page.map = null;
      page.mapVersion = null;
      setStatus("down", "this building has no map yet");
      return;
    }
    throw e;
  }
  if (!page.map.floors.some((f) => f.id === page.floor)) page.floor = page.map.floors[0].id;
  page.view.showFloor(page.map, page.floor);
  await loadPlan();
  page.inspector.mapChanged();
  page.dirty = true;
  refreshPanel();
}

async function loadPlan() {
  let plans = [];
  try {
    plans = await page.api.plans(page.building);
  } catch {
    // Plans are optional: the map works without them.
  }
  const plan = plans.find((p) => p.floor === page.floor);
  if (!plan) {
    page.view.setPlan(null);
    return;
  }
  try {
    const blob = await page.api.plan(page.building, page.floor);
    page.view.setPlan(URL.createObjectURL(blob), plan);
  } catch {
    page.view.setPlan(null);
  }
}

async function resync() {
  page.resyncedAt = performance.now();
  try {
    const all = await page.api.fixes(page.building);
    const now = performance.now();
    for (const f of all.fixes) page.users.apply(f, now);
    page.dirty = true;
    refreshPanel();
  } catch {
    // The feed will bring them.
  }
}

async function openBuilding(building) {
  if (page.feed) page.feed.stop();
  page.building = building;
  page.users = new Users();
  page.queue = [];
  page.floor = null;
  page.skipped = 0;
  const url = new URL(location.href);
  url.searchParams.set("building", building);
  history.replaceState(null, "", url);
  try {
    await loadMap();
  } catch (e) {
    setStatus("down", `cannot load the map: ${e.message}`);
  }
  setStatus("connecting", "connecting…");
  page.feed = new Feed(building, page.token, {
    status: setStatus,
    open: resync,
    message: onMessage,
    closed: onClosed,
  });
  page.feed.start();
}

/** A fix for the next animation frame. */
function queueFix(fix) {
  page.queue.push(fix);
  // A fix made with a newer map than the one drawn: fetch that map.
  if (page.mapVersion !== null && fix.map_version > page.mapVersion) reloadMap();
}

function onMessage(msg, parseMs) {
  window.retroloc.messages += 1;
  window.retroloc.messageMs += parseMs;
  switch (msg.type) {
    case "fix":
      queueFix(msg);
      break;
    case "fixes":
      for (const fix of msg.fixes) queueFix(fix);
      break;
    case "map":
      reloadMap();
      break;
    case "skipped":
      // The feed dropped fixes for this page: count them and catch up,
      // at most every few seconds (a slow page must not ask for more).
      page.skipped += msg.count || 0;
      if (performance.now() - page.resyncedAt > RESYNC_EVERY_MS) resync();
      break;
    default:
      break;
  }
}

async function onClosed(code, reason) {
  if (code === 1008 && /revoked|deleted/.test(reason)) {
    signOut(reason.includes("deleted") ? "This building was deleted." : REFUSED);
    return false;
  }
  try {
    await page.api.me();
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) {
      signOut(REFUSED);
      return false;
    }
  }
  return true;
}

let mapLoading = null;

/** Loads the building's latest map, once at a time. */
function reloadMap() {
  if (mapLoading) return;
  mapLoading = loadMap()
    .catch((e) => setStatus("down", `cannot load the new map: ${e.message}`))
    .finally(() => {
      mapLoading = null;
    });
}

function pickFloor(floorId) {
  if (!page.map || floorId === page.floor) return;
  page.floor = floorId;
  page.view.showFloor(page.map, floorId);
  loadPlan();
  page.inspector.floorChanged();
  page.dirty = true;
  refreshPanel();
}

function refreshPanel() {
  if (!page.token) return;
  const now = performance.now();
  if (page.map) renderFloors($("floors"), page.map.floors, page.floor, countByFloor(page.users), pickFloor);
  renderUsers($("user-rows"), $("user-summary"), page.users, $("user-filter").value.trim(), now);
  renderZones($("zone-rows"), page.map, page.users);
  // Staleness changes with time alone.
  page.dirty = true;
}

let fpsFrames = 0;
let fpsSince = performance.now();

function frame(now) {
  fpsFrames += 1;
  window.retroloc.frames += 1;
  if (now - fpsSince >= 1000) {
    window.retroloc.fps = (1000 * fpsFrames) / (now - fpsSince);
    fpsFrames = 0;
    fpsSince = now;
  }
  if (page.queue.length) {
    const t = performance.now();
    for (const fix of page.queue) page.users.apply(fix, t);
    page.queue.length = 0;
    page.dirty = true;
  }
  if (page.dirty && page.map && page.token) {
    const t = performance.now();
    page.canvas.draw(page.users, page.floor, t);
    window.retroloc.drawn = page.canvas.drawn;
    window.retroloc.drawMs += performance.now() - t;
    window.retroloc.draws += 1;
    page.dirty = false;
  }
  requestAnimationFrame(frame);
}

function boot() {
  // A link may carry the token in its fragment (never sent to a server):
  // keep it in this tab only and take it out of the address.
  const hash = new URLSearchParams(location.hash.slice(1));
  if (hash.has("token")) {
    sessionStorage.setItem(TOKEN_KEY, hash.get("token"));
    history.replaceState(null, "", location.pathname + location.search);
  }
  $("signin-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    signIn($("signin-token").value.trim());
    $("signin-token").value = "";
  });
  $("signout").addEventListener("click", () => signOut(""));
  $("building").addEventListener("change", (ev) => openBuilding(ev.target.value));
  $("user-filter").addEventListener("input", refreshPanel);
  for (const b of document.querySelectorAll(".tabs button")) {
    b.addEventListener("click", () => {
      for (const o of document.querySelectorAll(".tabs button")) o.classList.toggle("active", o === b);
      for (const t of document.querySelectorAll(".tab")) t.hidden = t.id !== `tab-${b.dataset.tab}`;
      if (b.dataset.tab === "inspect") page.inspector.open();
    });
  }
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (token) signIn(token);
  else showSignIn("");
}

boot();
