%YAML:1.0
--- !!map
"image_width": !!int "8"
'image_height': 6
camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [5, 0, 3.5, 0, 5, 2.5, 0, 0, 1]}
distortion_coefficients: |
  literal
...
--- second
