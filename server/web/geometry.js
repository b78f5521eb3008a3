// Poses of map.json and fixes in a floor's x, y (docs/FORMATS.md §1, §2).

/** The rotation matrix of a unit quaternion `[w, x, y, z]`, rows. */
export function rotation([w, x, y, z]) {
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

/** `R p + t`, only x and y. */
function placeXY(r, t, p) {
  return [
    r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
    r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
  ];
}

/**
 * A marker's outline on its floor: its four outer corners (top-left,
 * top-right, bottom-right, bottom-left of M) and the square of its
 * orientation cell, as floor `[x, y]`.
 */
export function markerOutline(marker, type) {
  const r = rotation(marker.rotation_wxyz);
  const t = marker.position_m;
  const e = type.edge_m / 2;
  const corners = [[-e, e, 0], [e, e, 0], [e, -e, 0], [-e, -e, 0]].map((p) => placeXY(r, t, p));
  const pitch = (type.edge_m - 2 * type.frame_m) / type.grid;
  const cx = -e + type.frame_m + pitch / 2;
  const cy = e - type.frame_m - pitch / 2;
  const h = type.cell_m / 2;
  const cell = [[cx - h, cy + h, 0], [cx + h, cy + h, 0], [cx + h, cy - h, 0], [cx - h, cy - h, 0]]
    .map((p) => placeXY(r, t, p));
  return { corners, cell };
}

/**
 * Heading of a fix: the direction of the camera's image x axis in the
 * floor, radians from the floor's x axis (as `retroloc run` prints it).
 */
export function headingRad(rotationWxyz) {
  const r = rotation(rotationWxyz);
  return Math.atan2(r[1][0], r[0][0]);
}
