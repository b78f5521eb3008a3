// The Leaflet map of one floor in metres (CRS.Simple: one unit a metre,
// latitude = y, longitude = x): the floor plan under everything, markers
// to scale and orientation outlined by type with their IDs when zoomed in,
// zones with their names, and the floor's coverage when asked for.
import { markerOutline } from "./geometry.js";

const L = window.L;

/** Outline colours of marker types, in the order map.json lists them. */
const TYPE_COLOURS = ["#c62828", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f", "#4e342e"];

/** Coverage colours (RGB) of points reading 0, 1, 2 and 3 or more markers. */
export const COVERAGE_COLOURS = [[211, 47, 47], [245, 124, 0], [251, 192, 45], [56, 142, 60]];

/** An ID label is shown once the smallest marker is this many pixels wide. */
const ID_LABEL_MIN_PX = 40;

const toLatLng = ([x, y]) => L.latLng(y, x);

/** The map view. `onMarker(marker, floor)` is called when a marker is clicked. */
export class MapView {
  constructor(element, onMarker) {
    this.map = L.map(element, {
      crs: L.CRS.Simple,
      minZoom: -3,
      maxZoom: 10,
      zoomSnap: 0.25,
      zoomDelta: 0.5,
      // Without zoom animation the user canvas and the panes agree at every frame.
      zoomAnimation: false,
      attributionControl: false,
    });
    this.onMarker = onMarker;
    this.renderer = L.canvas({ padding: 0.3 });
    this.layers = L.layerGroup().addTo(this.map);
    this.map.createPane("plans").style.zIndex = 250;
    this.map.createPane("coverage").style.zIndex = 260;
    this.plan = null;
    this.coverage = null;
    this.minEdgeM = 0.16;
    this.shownFloor = null;
    this.map.on("zoomend", () => this.updateLabels());
  }

  /** Pixels per metre at the current zoom. */
  pxPerMetre() {
    return this.map.getZoomScale(this.map.getZoom(), 0);
  }

  /** Draws `floorId` of `mapJson`; fits the view when the floor changes. */
  showFloor(mapJson, floorId) {
    this.layers.clearLayers();
    const floor = mapJson.floors.find((f) => f.id === floorId);
    if (!floor) return;
    const typeNames = Object.keys(mapJson.marker_types);
    this.minEdgeM = Math.min(...typeNames.map((t) => mapJson.marker_types[t].edge_m));
    const bounds = L.latLngBounds([]);
    for (const zone of floor.zones || []) {
      const poly = L.polygon(zone.polygon_m.map(toLatLng), {
        renderer: this.renderer,
        color: "#5b4a9b",
        weight: 1.5,
        dashArray: "6 4",
        fillColor: "#8e7cc3",
        fillOpacity: 0.08,
        interactive: false,
      });
      poly.bindTooltip(zone.name || zone.id, { permanent: true, direction: "center", className: "zone-label" });
      this.layers.addLayer(poly);
      zone.polygon_m.forEach((p) => bounds.extend(toLatLng(p)));
    }
    for (const marker of floor.markers) {
      const type = mapJson.marker_types[marker.type];
      if (!type) continue;
      const colour = TYPE_COLOURS[typeNames.indexOf(marker.type) % TYPE_COLOURS.length];
      const { corners, cell } = markerOutline(marker, type);
      const outline = L.polygon(corners.map(toLatLng), {
        renderer: this.renderer,
        color: colour,
        weight: 1.5,
        fillColor: colour,
        fillOpacity: 0.06,
      });
      outline.on("click", () => this.onMarker(marker, floor));
      outline.bindTooltip(String(marker.id), { permanent: true, direction: "center", className: "marker-id" });
      this.layers.addLayer(outline);
      this.layers.addLayer(
        L.polygon(cell.map(toLatLng), {
          renderer: this.renderer,
          stroke: false,
          fillColor: colour,
          fillOpacity: 0.9,
          interactive: false,
        }),
      );
      corners.forEach((p) => bounds.extend(toLatLng(p)));
    }
    if (this.shownFloor !== floorId && bounds.isValid()) {
      this.map.fitBounds(bounds.pad(0.08));
    }
    this.shownFloor = floorId;
    this.updateLabels();
  }

  /** Marker IDs are drawn only where they fit. */
  updateLabels() {
    const show = this.minEdgeM * this.pxPerMetre() >= ID_LABEL_MIN_PX;
    this.map.getContainer().classList.toggle("show-ids", show);
  }

  /**
   * Puts a floor plan image (an object URL) under the markers. `placement`:
   * `m_per_px`, `x_m`, `y_m` (the image's top-left corner), `rotation_deg`
   * (counter-clockwise), `width_px`, `height_px`. `null` removes it.
   */
  setPlan(url, placement) {
    if (this.plan) {
      this.map.off("zoom viewreset", this.plan.update);
      this.plan.img.remove();
      URL.revokeObjectURL(this.plan.url);
      this.plan = null;
    }
    if (!url) return;
    const img = L.DomUtil.create("img", "plan-image", this.map.getPane("plans"));
    img.alt = "floor plan";
    img.width = placement.width_px;
    img.height = placement.height_px;
    img.src = url;
    const update = () => {
      // Image pixel (u, v) is floor (x, y) + R(θ)(u m, -v m); the screen's y
      // points down, so on screen it is origin + k [[c, s], [-s, c]] (u, v).
      const k = placement.m_per_px * this.pxPerMetre();
      const th = ((placement.rotation_deg || 0) * Math.PI) / 180;
      const o = this.map.latLngToLayerPoint(L.latLng(placement.y_m || 0, placement.x_m || 0));
      const c = k * Math.cos(th);
      const s = k * Math.sin(th);
      img.style.transform = `matrix(${c}, ${-s}, ${s}, ${c}, ${o.x}, ${o.y})`;
    };
    this.map.on("zoom viewreset", update);
    update();
    this.plan = { img, url, update };
  }

  /**
   * Draws a floor's coverage (`GET …/floors/{floor}/coverage`) over the plan
   * and under the markers: one square a grid point, centred on it, coloured
   * by the markers read there (COVERAGE_COLOURS). `null` removes it.
   */
  async setCoverage(coverage) {
    this.coverageCalls = (this.coverageCalls || 0) + 1;
    const call = this.coverageCalls;
    const drop = () => {
      if (!this.coverage) return;
      this.coverage.layer.remove();
      URL.revokeObjectURL(this.coverage.url);
      this.coverage = null;
    };
    if (!coverage) {
      drop();
      return;
    }
    const { columns, rows, counts, step_m: step } = coverage;
    const [x0, y0] = coverage.area_m;
    const canvas = document.createElement("canvas");
    canvas.width = columns;
    canvas.height = rows;
    const ctx = canvas.getContext("2d");
    const image = ctx.createImageData(columns, rows);
    for (let r = 0; r < rows; r += 1) {
      for (let c = 0; c < columns; c += 1) {
        const colour = COVERAGE_COLOURS[Math.min(counts[r * columns + c], COVERAGE_COLOURS.length - 1)];
        // Grid row 0 is the floor's y0, the image's bottom row.
        image.data.set([...colour, 255], ((rows - 1 - r) * columns + c) * 4);
      }
    }
    ctx.putImageData(image, 0, 0);
    const blob = await new Promise((resolve) => canvas.toBlob(resolve, "image/png"));
    if (call !== this.coverageCalls) return; // a later call draws instead
    drop();
    const url = URL.createObjectURL(blob);
    const half = step / 2;
    const bounds = L.latLngBounds(
      [y0 - half, x0 - half],
      [y0 + (rows - 1) * step + half, x0 + (columns - 1) * step + half],
    );
    const layer = L.imageOverlay(url, bounds, { pane: "coverage", className: "coverage-image", interactive: false });
    layer.addTo(this.map);
    this.coverage = { layer, url, data: coverage };
  }
}
