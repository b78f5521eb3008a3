image_width: 64
image_height: 48
camera_matrix:
  rows: 3
  cols: 3
  dt: f
  data:
    - 40
    - 0
    - 31.5
    - 0
    - 40
    - 23.5
    - 0
    - 0
    - 1
distortion_coefficients: {rows: 1, cols: 4, data: [0.1, -0.01, 0, 0]}
