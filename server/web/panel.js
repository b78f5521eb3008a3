// The page around the map: floor switcher with user counts, the list of
// users, zone occupancy, and the map inspector. Everything from the
// server is put in the page as text, never as HTML.
import { Users } from "./users.js";

/** Rows of the user list drawn at most (the filter finds the others). */
const MAX_ROWS = 300;

/** An element with text and optional class. */
export function el(tag, text, className) {
  const e = document.createElement(tag);
  if (text !== undefined && text !== null) e.textContent = String(text);
  if (className) e.className = className;
  return e;
}

function row(cells, className) {
  const tr = el("tr", null, className);
  for (const c of cells) tr.appendChild(el("td", c));
  return tr;
}

/** A length in metres as a person reads it: mm below 1 cm. */
const length = (m) => (m < 0.01 ? `${(m * 1000).toFixed(1)} mm` : `${(m * 100).toFixed(1)} cm`);

const age = (ms) => (ms < 10000 ? `${(ms / 1000).toFixed(1)} s` : `${Math.round(ms / 1000)} s`);

/** The floor buttons: `onPick(floorId)` on a click. */
export function renderFloors(nav, floors, current, counts, onPick) {
  nav.replaceChildren(
    ...floors.map((f) => {
      const b = el("button", `${f.id} (${counts.get(f.id) || 0})`, f.id === current ? "active" : "");
      b.type = "button";
      b.dataset.floor = f.id;
      b.title = f.name || f.id;
      b.addEventListener("click", () => onPick(f.id));
      return b;
    }),
  );
}

/** Users on each floor. */
export function countByFloor(users) {
  const counts = new Map();
  for (const u of users.byName.values()) {
    const f = Users.floorOf(u);
    if (f) counts.set(f, (counts.get(f) || 0) + 1);
  }
  return counts;
}

/** The user list, filtered by `filter` (a substring of the name). */
export function renderUsers(tbody, summary, users, filter, now) {
  const all = [...users.byName.values()].sort((a, b) => a.name.localeCompare(b.name));
  const matching = filter ? all.filter((u) => u.name.includes(filter)) : all;
  const stale = all.filter((u) => Users.isStale(u, now)).length;
  summary.textContent = `${all.length} users, ${stale} stale` +
    (matching.length > MAX_ROWS ? `; showing ${MAX_ROWS} of ${matching.length}` : "");
  tbody.replaceChildren(
    ...matching.slice(0, MAX_ROWS).map((u) => {
      const f = u.fix;
      const zone = f.zones && f.zones.length ? f.zones.map((z) => z.name || z.id).join(", ") : "";
      const acc = f.accuracy_radius_m == null ? "" : length(f.accuracy_radius_m);
      const tr = row(
        [u.name, Users.floorOf(u) || (f.reason ? "no fix" : ""), zone, acc, age(now - u.seenAt)],
        Users.isStale(u, now) ? "stale" : "",
      );
      tr.dataset.user = u.name;
      if (f.reason) tr.title = f.reason;
      return tr;
    }),
  );
}

/** Zone occupancy: users in each zone of the map, by floor. */
export function renderZones(tbody, mapJson, users) {
  const counts = new Map();
  for (const u of users.byName.values()) {
    const floor = Users.floorOf(u);
    if (!floor) continue;
    for (const z of u.fix.zones || []) {
      const key = `${floor}/${z.id}`;
      counts.set(key, (counts.get(key) || 0) + 1);
    }
  }
  const rows = [];
  for (const floor of mapJson ? mapJson.floors : []) {
    for (const z of floor.zones || []) {
      const tr = row([z.name || z.id, floor.id, counts.get(`${floor.id}/${z.id}`) || 0]);
      tr.dataset.zone = z.id;
      rows.push(tr);
    }
  }
  if (!rows.length) rows.push(row(["This map has no zones.", "", ""]));
  tbody.replaceChildren(...rows);
}
