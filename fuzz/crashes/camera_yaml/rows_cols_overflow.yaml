image_width: 640
image_height: 480
camera_matrix:
  rows: 4294967296
  cols: 4294967296
  data: []
distortion_coefficients: [0]
