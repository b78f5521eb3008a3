image_width: 640
image_height: 480
camera_matrix:
  - [382, 0, 319.5]
  - [0, 382, 239.5]
  - [0, 0, 1]
distortion_coefficients:
  - [-0.28, 0.09, 0, 0, -0.012]
