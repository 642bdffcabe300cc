name: boxes_moved
description: >
  Boxes are moved mid-scenario and then stay (the historical background must absorb them) while an
  intruder walks.
duration_s: 45
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.45
boxes:
  - id: crate_a
    center_m: [2.0, 1.2]
    size_m: [0.7, 0.7, 0.8]
    rgb: [40, 40, 45]
    moves: [{t_s: 8.0, center_m: [4.6, 1.2], yaw_rad: 0.3}]
  - id: crate_b
    center_m: [7.2, 5.2]
    size_m: [0.8, 0.6, 0.6]
    rgb: [150, 110, 70]
    moves: [{t_s: 15.0, center_m: [6.6, 3.3], yaw_rad: 0.0}]
intruders:
  - id: p1
    path_m: [[0.6, 3.5], [3.0, 4.8], [5.2, 4.6], [5.5, 5.5]]
    speed_mps: 1.3
    start_s: 20.0
    stops: [{waypoint: 2, duration_s: 2.0}]
    colours_rgb: [[35, 35, 35], [40, 150, 60], [235, 235, 235]]
    voice: {text: "Someone moved the boxes.", voice: "en", start_s: 24.0}
robot:
  id: robot
  home: {x_m: 0.8, y_m: 5.2, heading_rad: 0.0}
sensors:
  arrays:
    - {id: array1, x_m: 2.0, y_m: 3.0, heading_rad: 0.0, height_m: 1.2, n_mics: 32, diameter_m: 0.30}
  cameras:
    - id: cam1
      fps: 15
      noise_sigma: 2.5
      model: {xi: 0.9, gamma_x: 230, gamma_y: 230, cx: 319.5, cy: 239.5, width_px: 640, height_px: 480,
              rim_radius_px: 235, inner_radius_px: 12, x_m: 5.5, y_m: 2.5, height_m: 2.4, yaw_rad: 0.0}
lighting: {gain: 1.0, drift_amplitude: 0.10, drift_period_s: 30.0, gradient_amplitude: 0.06}
clutter:
  - {polygon_m: [[7.3, 3.2], [7.9, 3.2], [7.9, 4.2], [7.3, 4.2]], freq_hz: 1.3}
acoustics: {background_snr_db: 25.0}
