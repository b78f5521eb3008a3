{image_width: 8, image_height: 6, camera_matrix: [5, 0, 3.5, 0, 5, 2.5, 0, 0, 1], distortion_coefficients: []}
