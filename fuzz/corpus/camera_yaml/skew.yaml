%YAML:1.0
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
   data: [ 382., 1., 3.1950000000000000e+02, 0., 382.,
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
