// The Leaflet map of one floor in metres (CRS.Simple: one unit a metre,
// latitude = y, longitude = x): the floor plan under everything, markers
// to scale and orientation outlined by type with their IDs when zoomed in,
// zones with their names.
import { markerOutline } from "./geometry.js";

const L = window.L;

/** Outline colours of marker types, in the order map.json lists them. */
const TYPE_COLOURS = ["#c62828", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f", "#4e342e"];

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
    this.plan = null;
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
}
