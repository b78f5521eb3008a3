#!/usr/bin/env python3
"""Writes the seed corpora of the fuzz targets into fuzz/corpus/<target>/.

    python3 fuzz/make_corpus.py

Deterministic and dependency-free (zlib, struct): re-running it rewrites the
same files. Every seed is small (well under 64 KB). The inputs are the
examples of FORMATS.md / docs/PROTOCOL.md, the unit tests of proto/ and
server/, the sim scene sim/scenes/hostile-brisk.json (its map), and frames
and pair messages built here per FORMATS.md §5 and server/src/frames.rs,
plus near-valid variants (one rule broken each) so the fuzzers start next
to every error path.
"""

import json
import os
import struct
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
CORPUS = os.path.join(HERE, "corpus")


def write(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    assert len(data) < 64 << 10, (target, name, len(data))
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def compact(v):
    return json.dumps(v, separators=(",", ":"))


# ---------------------------------------------------------------- map.json

MAP_EXAMPLE = r"""{
  "building": "demo-hall",
  "name": "Demo hall",
  "marker_types": {
    "small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01},
    "large": {"edge_m": 0.28, "frame_m": 0.01, "grid": 4, "cell_m": 0.02}
  },
  "floors": [
    {"id": "1F", "name": "First floor", "ordinal": 0, "elevation_m": 0.0,
     "markers": [
       {"id": 17, "type": "small",
        "position_m": [0.52, 0.30, 2.70],
        "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}
     ],
     "zones": [{"id": "r204", "name": "Room 204",
        "polygon_m": [[0, 0], [4, 0], [4, 3], [0, 3]]}]}
  ]
}"""

MAP_SESSION = r"""{"building": "b", "name": "B",
        "marker_types": {"small": {"edge_m": 0.16, "frame_m": 0.01, "grid": 4, "cell_m": 0.01}},
        "floors": [{"id": "1F", "name": "First", "ordinal": 0, "elevation_m": 0.0,
            "markers": [{"id": 17, "type": "small", "position_m": [0.5, 0.3, 2.7], "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]}]}]}"""


def maps():
    write("map", "formats_example.json", MAP_EXAMPLE)
    write("map", "session_test.json", MAP_SESSION)
    scene = json.load(open(os.path.join(REPO, "sim/scenes/hostile-brisk.json")))
    write("map", "hostile_brisk.json", compact(scene["map"]))
    base = json.loads(MAP_EXAMPLE)
    two = json.loads(MAP_EXAMPLE)
    two["marker_types"]["g6"] = {"edge_m": 0.3, "frame_m": 0.01, "grid": 6, "cell_m": 0.03}
    two["floors"].append({
        "id": "2F", "name": "Second", "ordinal": 1, "elevation_m": 3.5,
        "markers": [
            {"id": 4000, "type": "large", "position_m": [1, 2, 2.7],
             "rotation_wxyz": [0.0, 0.7071068, 0.7071068, 0.0]},
            {"id": 99999, "type": "g6", "position_m": [2, 1, 2.7],
             "rotation_wxyz": [0.0, 1.0, 0.0, 0.0]},
        ],
        "zones": [{"id": "hall", "polygon_m": [[0, 0], [5, 0], [5, 2], [3, 2], [3, 4], [0, 4]]}],
    })
    write("map", "two_floors_zones.json", json.dumps(two, indent=1))

    def broken(name, edit):
        v = json.loads(MAP_EXAMPLE)
        edit(v)
        write("map", name, compact(v))

    broken("bad_type.json", lambda v: v["floors"][0]["markers"][0].update(type="tiny"))
    broken("bad_building.json", lambda v: v.update(building="Demo Hall"))
    broken("id_too_big.json", lambda v: v["floors"][0]["markers"][0].update(id=5000))
    broken("not_unit.json", lambda v: v["floors"][0]["markers"][0].update(rotation_wxyz=[0, 2, 0, 0]))
    broken("dup_marker.json", lambda v: v["floors"][0]["markers"].append(dict(v["floors"][0]["markers"][0])))
    broken("frame_too_wide.json", lambda v: v["marker_types"]["small"].update(frame_m=0.1))
    broken("crossing_polygon.json",
           lambda v: v["floors"][0]["zones"][0].update(polygon_m=[[0, 0], [4, 3], [4, 0], [0, 3]]))
    broken("short_position.json", lambda v: v["floors"][0]["markers"][0].update(position_m=[0, 1]))
    broken("no_floors.json", lambda v: v.update(floors=[]))
    broken("dup_floor.json", lambda v: v["floors"].append(dict(v["floors"][0], markers=[])))
    broken("grid_99.json", lambda v: v["marker_types"]["small"].update(grid=99))
    write("map", "truncated.json", MAP_EXAMPLE[:200])
    write("map", "array.json", "[]")
    write("map", "open_brace.json", "{")


# ------------------------------------------------------------- camera.json

CAMERA = ('{"width": 640, "height": 480,\n "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5,\n'
          ' "dist": [-0.28, 0.09, 0.0, 0.0, -0.012]}')

# As OpenCV's calibration sample writes it (proto/src/opencv.rs tests).
OPENCV_YAML = """%YAML:1.0
---
calibration_time: "Tue 05 Mar 2024 10:12:31 AM CET"
nframes: 25
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
# flags:  +fix_principal_point +zero_tangent_dist
flags: 12
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 382., 0., 3.1950000000000000e+02, 0., 382.,
       2.3950000000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.8000000000000003e-01, 9.0000000000000002e-02, 0., 0.,
       -1.2000000000000000e-02 ]
avg_reprojection_error: 3.1284123451234510e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 3.01234543e-01, 3.20987654e-01 ]
extrinsic_parameters: !!opencv-matrix
   rows: 2
   cols: 6
   dt: d
   data: [ -1.0e-01, 2.0e-02, 3.0e+00, 1.0e-01, 2.0e-01, 5.0e-01,
       -1.1e-01, 2.1e-02, 3.1e+00, 1.1e-01, 2.1e-01, 5.1e-01 ]
"""

OPENCV_JSON = """{
    "calibration_time": "Tue 05 Mar 2024 10:12:31 AM CET",
    "image_width": 640,
    "image_height": 480,
    "flags": 0,
    "camera_matrix": {
        "type_id": "opencv-matrix",
        "rows": 3,
        "cols": 3,
        "dt": "d",
        "data": [ 3.8200000000000000e+02, 0.0, 3.1950000000000000e+02, 0.0,
            3.8200000000000000e+02, 2.3950000000000000e+02, 0.0, 0.0, 1.0 ]
    },
    "distortion_coefficients": {
        "type_id": "opencv-matrix",
        "rows": 1,
        "cols": 5,
        "dt": "d",
        "data": [ -2.8000000000000003e-01, 9.0000000000000002e-02, 0.0, 0.0,
            -1.2000000000000000e-02 ]
    },
    "avg_reprojection_error": 3.1284123451234510e-01
}"""

ROS_YAML = ("image_width: 640\nimage_height: 480\ncamera_name: narrow\ncamera_matrix:\n  rows: 3\n"
            "  cols: 3\n  data: [382, 0, 319.5, 0, 382, 239.5, 0, 0, 1]\ndistortion_model: plumb_bob\n"
            "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.28, 0.09, 0, 0, -0.012]\n")

NESTED_JSON = """{"image_width": 640, "image_height": 480,
   "camera_matrix": [[382, 0, 319.5], [0, 382, 239.5], [0, 0, 1]],
   "distortion_coefficients": [[-0.28, 0.09, 0, 0, -0.012]]}"""


def cameras():
    t = "camera_json"
    write(t, "formats_example.json", CAMERA)
    small = '{"width": 8, "height": 6, "fx": 5, "fy": 5, "cx": 3.5, "cy": 2.5%s}'
    write(t, "no_dist.json", small % "")
    write(t, "short_dist.json", small % ', "dist": [-0.1]')
    write(t, "gamma_linear.json", small % ', "gamma": 1.0')
    write(t, "gamma_bad.json", small % ', "gamma": 7')
    write(t, "rational.json", small % ', "dist": [-0.1, 0.01, 0, 0, 0.001, 0.002, 0, 0]')
    write(t, "fx_string.json", '{"width": 8, "height": 6, "fx": "a"}')
    write(t, "fx_negative.json", '{"width": 8, "height": 6, "fx": -5, "fy": 5, "cx": 3.5, "cy": 2.5}')
    write(t, "unknown_field.json", small % ', "skew": 0')
    write(t, "opencv_json.json", OPENCV_JSON)
    write(t, "opencv_yaml.yaml", OPENCV_YAML)
    write(t, "truncated.json", CAMERA[:40])

    t = "camera_yaml"
    write(t, "opencv.yaml", OPENCV_YAML)
    write(t, "opencv_no_dashes.yaml", OPENCV_YAML.replace("---\n", ""))
    write(t, "ros.yaml", ROS_YAML)
    write(t, "opencv.json", OPENCV_JSON)
    write(t, "opencv_dots.json", OPENCV_JSON.replace("0.0,", "0.,"))
    write(t, "nested_lists.json", NESTED_JSON)
    write(t, "nested_lists.yaml",
          "image_width: 640\nimage_height: 480\ncamera_matrix:\n  - [382, 0, 319.5]\n"
          "  - [0, 382, 239.5]\n  - [0, 0, 1]\ndistortion_coefficients:\n  - [-0.28, 0.09, 0, 0, -0.012]\n")
    write(t, "rational.yaml", OPENCV_YAML.replace("rows: 5\n", "rows: 8\n").replace(
        "-1.2000000000000000e-02 ]", "-1.2000000000000000e-02, 1e-3, 0., 0. ]"))
    write(t, "fourteen.yaml", OPENCV_YAML.replace("rows: 5\n", "rows: 14\n").replace(
        "-1.2000000000000000e-02 ]", "-1.2000000000000000e-02, 0., 0., 0., 0., 0., 0., 0., 0., 0.1 ]"))
    write(t, "skew.yaml", OPENCV_YAML.replace("382., 0., 3.19", "382., 1., 3.19"))
    write(t, "nan.yaml", OPENCV_YAML.replace("-1.2000000000000000e-02 ]", ".Nan ]"))
    write(t, "bad_indent.yaml", OPENCV_YAML.replace("   cols: 3\n", "  cols: 3\n"))
    write(t, "unclosed.yaml", OPENCV_YAML.replace("0., 1. ]", "0., 1. "))
    write(t, "alias.yaml", ROS_YAML.replace("camera_matrix:\n", "camera_matrix: &k\n")
          + "extra: *k\n")
    write(t, "block_style.yaml",
          "image_width: 64\nimage_height: 48\ncamera_matrix:\n  rows: 3\n  cols: 3\n  dt: f\n  data:\n"
          + "".join("    - %s\n" % x for x in [40, 0, 31.5, 0, 40, 23.5, 0, 0, 1])
          + "distortion_coefficients: {rows: 1, cols: 4, data: [0.1, -0.01, 0, 0]}\n")
    write(t, "flow_doc.yaml",
          '{image_width: 8, image_height: 6, camera_matrix: [5, 0, 3.5, 0, 5, 2.5, 0, 0, 1],'
          ' distortion_coefficients: []}\n')
    write(t, "quoted_anchor_tag.yaml",
          '%YAML:1.0\n--- !!map\n"image_width": !!int "8"\n\'image_height\': 6\n'
          'camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [5, 0, 3.5, 0, 5, 2.5, 0, 0, 1]}\n'
          'distortion_coefficients: |\n  literal\n...\n--- second\n')


# ------------------------------------------------------------------ frames

def png_chunk(kind, body):
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


def filter_rows(rows, bpp, ftype):
    """Applies PNG filter `ftype` (0-4, or None: cycle) to byte rows."""
    out = b""
    prev = bytes(len(rows[0])) if rows else b""
    for i, row in enumerate(rows):
        f = i % 5 if ftype is None else ftype
        line = bytearray()
        for x, v in enumerate(row):
            a = row[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            pred = [0, a, b, (a + b) // 2, paeth(a, b, c)][f]
            line.append((v - pred) & 0xFF)
        out += bytes([f]) + bytes(line)
        prev = row
    return out


ADAM7 = [(0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2)]


def png(w, h, pixel, depth=8, color=0, ftype=None, interlace=False, extra=b"", plte=None):
    """A PNG whose sample (x, y, channel) is pixel(x, y, ch) (0-255 or 0-65535)."""
    channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}[color]
    bps = max(1, depth // 8)

    def row_bytes(xs, y):
        if depth < 8:
            bits = []
            for x in xs:
                bits.append(pixel(x, y, 0) & ((1 << depth) - 1))
            per = 8 // depth
            out = bytearray()
            for i in range(0, len(bits), per):
                byte = 0
                for j, v in enumerate(bits[i:i + per]):
                    byte |= v << (8 - depth * (j + 1))
                out.append(byte)
            return bytes(out)
        out = bytearray()
        for x in xs:
            for ch in range(channels):
                v = pixel(x, y, ch)
                out += v.to_bytes(bps, "big")
        return bytes(out)

    bpp = max(1, channels * depth // 8)
    if interlace:
        raw = b""
        for x0, y0, dx, dy in ADAM7:
            xs = list(range(x0, w, dx))
            ys = list(range(y0, h, dy))
            if xs and ys:
                raw += filter_rows([row_bytes(xs, y) for y in ys], bpp, ftype)
    else:
        raw = filter_rows([row_bytes(range(w), y) for y in range(h)], bpp, ftype)
    ihdr = struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, 1 if interlace else 0)
    body = b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + extra
    if plte is not None:
        body += png_chunk(b"PLTE", plte)
    return body + png_chunk(b"IDAT", zlib.compress(raw, 9)) + png_chunk(b"IEND", b"")


def ramp(x, y, ch):
    return (x * 4 + y * 3 + ch * 50) & 0xFF


def ramp16(x, y, ch):
    return (x * 1000 + y * 700) & 0xFFFF


def pgm(w, h, pixel, maxval=255, comment=False):
    head = b"P5\n" + (b"# retroloc seed\n" if comment else b"") + b"%d %d\n%d\n" % (w, h, maxval)
    if maxval > 255:
        data = b"".join(struct.pack(">H", pixel(x, y, 0) % (maxval + 1)) for y in range(h) for x in range(w))
    else:
        data = bytes(pixel(x, y, 0) % (maxval + 1) for y in range(h) for x in range(w))
    return head + data


def frames():
    t = "frame_file"
    out = {
        "gray8_64x48.png": png(64, 48, ramp, ftype=0),
        "gray8_64x48_filters.png": png(64, 48, ramp, ftype=None),
        "gray8_4x3.png": png(4, 3, ramp, ftype=0),
        "gray16_64x48.png": png(64, 48, ramp16, depth=16, ftype=1),
        "gray4_64x48.png": png(64, 48, lambda x, y, c: (x + y) & 15, depth=4, ftype=2),
        "gray1_16x8.png": png(16, 8, lambda x, y, c: (x ^ y) & 1, depth=1, ftype=0),
        "gray8_64x48_adam7.png": png(64, 48, ramp, interlace=True, ftype=4),
        "gray_alpha_8x6.png": png(8, 6, ramp, color=4, ftype=3),
        "rgb_8x6.png": png(8, 6, ramp, color=2, ftype=4),
        "palette_8x6.png": png(8, 6, lambda x, y, c: (x + y) & 3, color=3, ftype=0,
                               plte=bytes(range(12))),
        "gray8_trns_8x6.png": png(8, 6, ramp, extra=png_chunk(b"tRNS", b"\x00\x07")),
        "gray8_64x48_truncated.png": png(64, 48, ramp)[:80],
        "gray8_64x48.pgm": pgm(64, 48, ramp),
        "gray8_64x48_comment.pgm": pgm(64, 48, ramp, comment=True),
        "gray16_64x48.pgm": pgm(64, 48, ramp16, maxval=65535),
        "gray_maxval_100_4x3.pgm": pgm(4, 3, ramp, maxval=100),
        "ascii_4x3.pgm": b"P2\n4 3\n255\n" + b" ".join(b"%d" % ramp(x, y, 0) for y in range(3) for x in range(4)) + b"\n",
        "rgb_4x3.ppm": b"P6\n4 3\n255\n" + bytes(ramp(x, y, c) for y in range(3) for x in range(4) for c in range(3)),
        "bits_8x2.pbm": b"P4\n8 2\n\x55\xaa",
        "gray_4x3.pam": (b"P7\nWIDTH 4\nHEIGHT 3\nDEPTH 1\nMAXVAL 255\nTUPLTYPE GRAYSCALE\nENDHDR\n"
                         + bytes(ramp(x, y, 0) for y in range(3) for x in range(4))),
        "pgm_short_data.pgm": pgm(64, 48, ramp)[:200],
    }
    for name, data in out.items():
        write(t, name, data)


def pair_message(width, height, encoding, on, off, capture_ms=1765630002000, seq=17):
    head = b"RLP1" + struct.pack("<QQHHB", capture_ms, seq, width, height, encoding) + b"\0\0\0"
    assert len(head) == 28
    if encoding == 1:
        return head + struct.pack("<I", len(on)) + on + struct.pack("<I", len(off)) + off
    return head + on + off


def pairs():
    t = "pair_message"
    on, off = png(64, 48, ramp), png(64, 48, lambda x, y, c: 3)
    raw = lambda w, h, v: bytes((v + i) & 0xFF for i in range(w * h))
    out = {
        "raw_3x2.bin": pair_message(3, 2, 0, bytes([1] * 6), bytes([2] * 6), capture_ms=5, seq=7),
        "raw_64x48.bin": pair_message(64, 48, 0, raw(64, 48, 9), raw(64, 48, 1)),
        "png_64x48.bin": pair_message(64, 48, 1, on, off, capture_ms=0, seq=0),
        "png_3x2.bin": pair_message(3, 2, 1, png(3, 2, ramp), png(3, 2, ramp)),
        "pgm_64x48.bin": pair_message(64, 48, 1, pgm(64, 48, ramp), pgm(64, 48, ramp16, maxval=65535)),
        "png_wrong_size.bin": pair_message(32, 24, 1, on, off),
        "rgb_png.bin": pair_message(8, 6, 1, png(8, 6, ramp, color=2), png(8, 6, ramp, color=2)),
        "raw_short.bin": pair_message(3, 2, 0, bytes(6), bytes(5)),
        "unknown_encoding.bin": pair_message(3, 2, 2, bytes(6), bytes(6)),
        "empty_size.bin": pair_message(0, 2, 0, b"", b""),
        "trailing.bin": pair_message(3, 2, 1, png(3, 2, ramp), png(3, 2, ramp)) + b"xx",
        "header_only.bin": pair_message(640, 480, 1, b"", b"")[:28],
        "junk.bin": b"junk",
    }
    for name, data in out.items():
        write(t, name, data)


# ----------------------------------------------------- session and HTTP JSON

DET = ('{"id": 17, "grid": 4, "corners_px": [[301.21, 188.03], [352.90, 187.62], '
       '[353.31, 239.44], [301.58, 239.80]], "score": 0.93%s}')


def sessions():
    t = "session_message"
    out = {
        "hello.json": '{"type": "hello", "building": "b", "user": "u"}',
        "hello_camera.json": ('{"type": "hello", "building": "demo-hall", "user": "alice",\n'
                              ' "camera": {"width": 640, "height": 480, "fx": 382.0, "fy": 382.0, '
                              '"cx": 319.5, "cy": 239.5}}'),
        "hello_camera_dist.json": '{"type": "hello", "building": "demo-hall", "user": "alice", "camera": %s}' % CAMERA,
        "hello_bad_camera.json": ('{"type": "hello", "building": "b", "user": "u", "camera": '
                                  '{"width": 0, "height": 480, "fx": 382.0, "fy": 382.0, "cx": 319.5, "cy": 239.5, "gamma": 9}}'),
        "detections.json": ('{"type": "detections", "seq": 17, "capture_ms": 1765630002000,\n'
                            ' "detections": [%s]}' % (DET % "")),
        "detections_sigma_guided.json": ('{"type": "detections", "detections": [%s, %s]}'
                                         % (DET % ', "corner_sigma_px": [0.05, 0.05, 0.06, 0.05]',
                                            DET % ', "guided": true')),
        "detections_empty.json": '{"type": "detections", "seq": 1, "detections": []}',
        "detections_bad_grid.json": '{"type": "detections", "detections": [%s]}' % (DET % "").replace('"grid": 4', '"grid": 9'),
        "detections_bad_id.json": '{"type": "detections", "detections": [%s]}' % (DET % "").replace('"id": 17', '"id": 4096'),
        "hello_missing_building.json": '{"type": "hello", "user": "u"}',
        "hello_stray.json": '{"type": "hello", "building": "b", "user": "u", "detections": []}',
        "no_type.json": '{"detections": []}',
        "unknown_type.json": '{"type": "x"}',
        "short_corners.json": ('{"type": "detections", "detections": [{"id": 1, "grid": 4, '
                               '"corners_px": [[0, 0]], "score": 1}]}'),
        "not_json.txt": "hello",
    }
    for name, data in out.items():
        write(t, name, data)

    t = "http_body"
    locate = ('{\n  "camera": %s,\n  "detections": [\n    %s\n  ],\n  "capture_ms": 1765630002000,\n'
              '  "user": "alice"\n}' % (CAMERA, DET % ', "corner_sigma_px": [0.05, 0.05, 0.06, 0.05]'))
    out = {
        "create_building.json": '{"id": "demo-hall", "name": "Demo hall"}',
        "create_building_no_name.json": '{"id": "b"}',
        "create_building_unknown.json": '{"id": "b", "extra": 1}',
        "create_token_submit.json": '{"role": "submit", "label": "wearable 12"}',
        "create_token_read.json": '{"role": "read"}',
        "create_token_bad_role.json": '{"role": "admin", "label": "x"}',
        "locate.json": locate,
        "locate_no_camera.json": '{"detections": [%s]}' % (DET % ', "guided": true'),
        "locate_empty.json": '{"detections": []}',
        "locate_bad_camera.json": '{"camera": {"width": 8, "height": 6, "fx": -5, "fy": 5, "cx": 3.5, "cy": 2.5}, "detections": []}',
        "locate_bad_grid.json": '{"detections": [%s]}' % (DET % "").replace('"grid": 4', '"grid": 2'),
        "locate_missing_grid.json": '{"detections": [{"id": 1, "corners_px": [[0,0],[1,0],[1,1],[0,1]], "score": 1}]}',
        "locate_huge_number.json": '{"detections": [], "capture_ms": 18446744073709551616}',
        "truncated.json": locate[:120],
    }
    for name, data in out.items():
        write(t, name, data)


# ------------------------------------------------------------- detect_pair

def marker_frame(w, h, stride, on, cells, cx, cy, edge_px, ambient=20):
    """A gray frame with one ceiling marker (large type: edge 0.28, frame
    0.01, 4x4 cells of 0.02) lit when `on`: bytes of `stride * h`."""
    img = bytearray([ambient] * (stride * h))
    s = edge_px / 0.28
    for y in range(h):
        for x in range(w):
            mx, my = (x + 0.5 - cx) / s, (cy - y - 0.5) / s
            if not (abs(mx) < 0.14 and abs(my) < 0.14):
                continue
            lit = abs(mx) >= 0.13 or abs(my) >= 0.13
            if not lit:
                p = 0.26 / 4
                col, row = int((mx + 0.13) // p), int((0.13 - my) // p)
                ox = mx + 0.13 - (col + 0.5) * p
                oy = 0.13 - my - (row + 0.5) * p
                lit = (row, col) in cells and abs(ox) < 0.01 and abs(oy) < 0.01
            if lit and on:
                img[y * stride + x] = 235
            elif lit:
                img[y * stride + x] = ambient + 4
    return bytes(img)


def detect_pairs():
    t = "detect_pair"
    cells = {(0, 0), (1, 2), (2, 1), (3, 2), (1, 1)}

    def seed(w, h, pad, camera, **kw):
        stride = w + pad
        head = bytes([w - 1, h - 1, pad, 1 if camera else 0])
        return (head + marker_frame(w, h, stride, True, cells, **kw)
                + marker_frame(w, h, stride, False, cells, **kw))

    write(t, "marker_96x72.bin", seed(96, 72, 0, False, cx=48, cy=36, edge_px=60))
    write(t, "marker_96x72_camera.bin", seed(96, 72, 0, True, cx=48, cy=36, edge_px=60))
    write(t, "marker_95x71_stride3.bin", seed(95, 71, 3, False, cx=40.3, cy=33.7, edge_px=44))
    write(t, "marker_edge_64x48.bin", seed(64, 48, 1, False, cx=10, cy=40, edge_px=40))
    write(t, "blank_16x12.bin", bytes([15, 11, 0, 0]) + bytes([30] * 192) + bytes([30] * 192))
    write(t, "tiny_2x2.bin", bytes([1, 1, 0, 1, 255, 0, 0, 255, 0, 0, 0, 0]))


def outlines():
    t = "outline"
    write(t, "l_with_hole.json", json.dumps({"type": "Feature", "properties": {"name": "L"},
        "geometry": {"type": "Polygon", "coordinates": [
            [[0, 0], [6, 0], [6, 2], [3, 2], [3, 4], [0, 4], [0, 0]],
            [[1, 1], [2, 1], [2, 2], [1, 2], [1, 1]]]}}))
    write(t, "collection_multi.json", compact({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "MultiPolygon", "coordinates": [
            [[[0, 0], [2, 0], [2, 2]]], [[[5, 5], [7, 5], [7, 7], [5, 7]]]]}},
        {"type": "Feature", "geometry": None}]}))
    write(t, "bare_triangle.json", '{"type":"Polygon","coordinates":[[[0,0],[3,0],[0,3]]]}')
    write(t, "degrees.json", '{"type":"Polygon","coordinates":[[[13.37,52.51],[13.38,52.51],[1e7,52.52]]]}')
    write(t, "point.json", '{"type":"Point","coordinates":[0,0]}')
    write(t, "truncated.json", '{"type":"Polygon","coordinates":[[[0,0],[3,')


if __name__ == "__main__":
    detect_pairs()
    maps()
    outlines()
    cameras()
    frames()
    pairs()
    sessions()
