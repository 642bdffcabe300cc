name: silent_intruder
description: An intruder in soft shoes who never speaks walks through the room; only the camera can see him.
duration_s: 25
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.45
boxes:
  - {id: cabinet, center_m: [1.0, 0.6], size_m: [1.2, 0.6, 1.1], rgb: [120, 120, 130]}
intruders:
  - id: p1
    path_m: [[7.4, 1.0], [5.0, 1.6], [3.0, 3.6], [1.8, 4.4], [3.5, 5.2], [6.0, 4.6], [6.8, 2.8]]
    speed_mps: 1.1
    start_s: 1.0
    stops: [{waypoint: 2, duration_s: 3.0}]
    colours_rgb: [[30, 30, 30], [60, 60, 160], [200, 200, 200]]
    footsteps: false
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
lighting: {gain: 1.0, drift_amplitude: 0.08, drift_period_s: 40.0, gradient_amplitude: 0.05}
clutter:
  - {polygon_m: [[7.3, 3.2], [7.9, 3.2], [7.9, 4.2], [7.3, 4.2]], freq_hz: 1.3}
acoustics: {background_snr_db: 25.0}
