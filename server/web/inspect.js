// The map inspector: the building's map versions, what changed between
// two of them, a clicked marker's details, the server's warnings (IDs too
// alike, markers no wearable has seen since the push), and the floor's
// coverage, drawn on the map when asked for.
import { el } from "./panel.js";
import { headingRad, rotation } from "./geometry.js";
import { COVERAGE_COLOURS } from "./mapview.js";

const when = (ms) => new Date(ms).toLocaleString();
const mm = (m) => `${(m * 1000).toFixed(1)} mm`;

/** The inspector in `root`; `page()` gives the page's state. */
export class Inspector {
  constructor(root, page) {
    this.root = root;
    this.page = page;
    this.versions = el("div");
    this.diff = el("div");
    this.marker = el("div");
    this.warnings = el("div");
    this.coverageOn = false;
    this.coverageText = el("div");
    const toggle = el("input");
    toggle.type = "checkbox";
    toggle.id = "coverage-toggle";
    toggle.addEventListener("change", () => this.showCoverage(toggle.checked));
    const label = el("label", " Show on the map");
    label.prepend(toggle);
    const legend = el("p", null, "legend");
    ["no marker", "1", "2", "3 or more"].forEach((t, k) => {
      // The swatches take the layer's own colours.
      const swatch = el("i", null, "swatch");
      swatch.style.background = `rgb(${COVERAGE_COLOURS[k].join(", ")})`;
      const item = el("span", ` ${t}`);
      item.prepend(swatch);
      legend.append(item);
    });
    root.append(
      el("h3", "Marker"),
      this.marker,
      el("h3", "Warnings"),
      this.warnings,
      el("h3", "Coverage"),
      label,
      legend,
      this.coverageText,
      el("h3", "Versions"),
      this.versions,
      this.diff,
    );
    this.marker.append(el("p", "Click a marker on the map.", "summary"));
  }

  /** The tab was opened: fetch what it shows. */
  async open() {
    await Promise.all([this.loadVersions(), this.loadWarnings()]);
  }

  /** A new map version arrived. */
  mapChanged() {
    if (!this.root.closest(".tab").hidden) this.open();
    this.loadCoverage();
  }

  /** Another floor is shown. */
  floorChanged() {
    this.loadCoverage();
  }

  /** The coverage layer is switched on or off. */
  showCoverage(on) {
    this.coverageOn = on;
    if (on) {
      this.loadCoverage();
    } else {
      this.page().view.setCoverage(null);
      this.coverageText.replaceChildren();
    }
  }

  /** Fetches the shown floor's coverage and draws it, when it is on. */
  async loadCoverage() {
    if (!this.coverageOn) return;
    const p = this.page();
    const [building, floor] = [p.building, p.floor];
    this.coverageText.replaceChildren(el("p", `Computing the coverage of floor ${floor}…`, "summary"));
    let c;
    try {
      c = await p.api.coverage(building, floor);
    } catch (e) {
      if (p.building !== building || p.floor !== floor) return;
      p.view.setCoverage(null);
      this.coverageText.replaceChildren(el("p", `Cannot compute the coverage: ${e.message}`, "warn"));
      return;
    }
    if (!this.coverageOn || p.building !== building || p.floor !== floor) return;
    await p.view.setCoverage(c);
    const pct = (s) => `${(100 * s).toFixed(1)} %`;
    const [one, two, three] = c.share_at_least;
    this.coverageText.replaceChildren(
      el("p", `Floor ${c.floor}, map version ${c.map_version}: ${pct(one)} of the area reads at least 1 marker, ` +
        `${pct(two)} at least 2, ${pct(three)} at least 3, at the worst of camera heights ` +
        `${c.heights_m[0]}–${c.heights_m[1]} m and tilts up to ${c.tilt_deg}° (grid ${c.step_m} m).`, "summary"),
    );
  }

  async loadVersions() {
    const p = this.page();
    let list;
    try {
      list = await p.api.versions(p.building);
    } catch (e) {
      this.versions.replaceChildren(el("p", `Cannot list the versions: ${e.message}`, "warn"));
      return;
    }
    const table = el("table", null, "list");
    table.append(el("thead"));
    table.tHead.append(tr(["Version", "Pushed", "Size"], "th"));
    const body = el("tbody");
    for (const v of [...list].reverse()) body.append(tr([v.version, when(v.created_ms), `${v.size_bytes} B`]));
    table.append(body);
    const from = select(list, Math.max(1, list.length - 1));
    const to = select(list, list.length);
    const go = el("button", "Compare");
    go.type = "button";
    go.addEventListener("click", () => this.compare(Number(from.value), Number(to.value)));
    const controls = el("p");
    controls.append("From ", from, " to ", to, " ", go);
    this.versions.replaceChildren(table, list.length > 1 ? controls : el("p", "One version only.", "summary"));
  }

  async compare(from, to) {
    const p = this.page();
    let d;
    try {
      d = await p.api.diff(p.building, from, to);
    } catch (e) {
      this.diff.replaceChildren(el("p", `Cannot compare: ${e.message}`, "warn"));
      return;
    }
    const out = [el("h3", `Changes from version ${from} to ${to}`)];
    let changed = 0;
    const list = (title, items, text, cls) => {
      if (!items || !items.length) return;
      changed += 1;
      out.push(el("p", `${title} (${items.length})`, cls));
      const ul = el("ul");
      for (const i of items) ul.append(el("li", text(i)));
      out.push(ul);
    };
    list("Markers added", d.markers_added, (m) => `${m.id} (${m.type}) on ${m.floor}`, "added");
    list("Markers removed", d.markers_removed, (m) => `${m.id} (${m.type}) on ${m.floor}`, "removed");
    list("Markers moved", d.markers_moved, (m) =>
      `${m.id} on ${m.floor}: ${mm(m.distance_m)}, turned ${m.rotation_deg.toFixed(2)}°`);
    list("Marker types changed", d.markers_type_changed, (m) => `${m.id}: ${m.from} → ${m.to}`);
    list("Markers moved to another floor", d.markers_floor_changed, (m) => `${m.id}: ${m.from} → ${m.to}`);
    list("Floors added", d.floors_added, (f) => f.name ? `${f.id} (${f.name})` : f.id, "added");
    list("Floors removed", d.floors_removed, (f) => f.name ? `${f.id} (${f.name})` : f.id, "removed");
    list("Floors changed", d.floors_changed, (f) => f.id);
    list("Zones added", d.zones_added, (z) => `${z.floor}/${z.name || z.id}`, "added");
    list("Zones removed", d.zones_removed, (z) => `${z.floor}/${z.name || z.id}`, "removed");
    list("Zones changed", d.zones_changed, (z) => `${z.floor}/${z.id}`);
    list("Marker types added", d.marker_types_added, (t) => t, "added");
    list("Marker types removed", d.marker_types_removed, (t) => t, "removed");
    list("Marker types changed", d.marker_types_changed, (t) => t);
    if (d.markers_unchanged !== undefined) out.push(el("p", `${d.markers_unchanged} markers unchanged.`, "summary"));
    if (!changed) out.push(el("p", "No markers, floors or zones changed.", "summary"));
    this.diff.replaceChildren(...out);
  }

  async loadWarnings() {
    const p = this.page();
    let w;
    try {
      w = await p.api.warnings(p.building);
    } catch (e) {
      this.warnings.replaceChildren(el("p", `Cannot load warnings: ${e.message}`, "warn"));
      return;
    }
    this.seen = new Map((w.seen || []).map((s) => [s.id, s]));
    const out = [];
    for (const c of w.close_pairs || []) {
      out.push(el("p", `IDs ${c.a} and ${c.b} (grid ${c.grid}) differ in only ${c.distance} cells ` +
        `under rotation; at least ${w.min_distance} wanted`, "warn"));
    }
    if (w.close_pairs_total > (w.close_pairs || []).length) {
      out.push(el("p", `… ${w.close_pairs_total} such pairs in all`, "warn"));
    }
    const unseen = w.unseen || [];
    if (unseen.length) {
      out.push(el("p", `${unseen.length} of the map's markers not seen by any wearable since version ` +
        `${w.map_version} was pushed: ` + unseen.slice(0, 40).join(", ") + (unseen.length > 40 ? " …" : ""), "warn"));
    }
    out.push(el("p", `${w.fixes_counted} fixes counted since ${when(w.counted_since_ms)}.`, "summary"));
    if (out.length === 1) out.unshift(el("p", "No warnings.", "summary"));
    this.warnings.replaceChildren(...out);
  }

  /** A marker's details. */
  showMarker(marker, floor) {
    const p = this.page();
    const type = p.map.marker_types[marker.type];
    const r = rotation(marker.rotation_wxyz);
    const tilt = (Math.acos(Math.max(-1, Math.min(1, -r[2][2]))) * 180) / Math.PI;
    const yaw = (headingRad(marker.rotation_wxyz) * 180) / Math.PI;
    const [x, y, z] = marker.position_m;
    const rows = [
      ["ID", marker.id],
      ["Type", `${marker.type} (${(type.edge_m * 100).toFixed(1)} cm, ${type.grid}×${type.grid})`],
      ["Floor", floor.name ? `${floor.id} — ${floor.name}` : floor.id],
      ["Position", `x ${x.toFixed(3)}  y ${y.toFixed(3)}  z ${z.toFixed(3)} m`],
      ["Facing", `${tilt.toFixed(1)}° from straight down, x axis at ${yaw.toFixed(1)}°`],
    ];
    const s = this.seen && this.seen.get(marker.id);
    if (s) rows.push(["Seen", `${s.fixes} fixes since the push${s.last_ms ? `, last ${when(s.last_ms)}` : ""}`]);
    const table = el("table", null, "list");
    for (const [k, v] of rows) table.append(tr([k, v]));
    this.marker.replaceChildren(table);
    this.marker.dataset.marker = marker.id;
  }
}

function tr(cells, tag = "td") {
  const row = el("tr");
  for (const c of cells) row.append(el(tag, c));
  return row;
}

function select(list, chosen) {
  const s = el("select");
  for (const v of list) {
    const o = el("option", v.version);
    o.value = v.version;
    if (v.version === chosen) o.selected = true;
    s.append(o);
  }
  return s;
}
