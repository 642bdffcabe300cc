name: one_intruder
description: One intruder walks a loop through the room, stops to look around, and speaks once.
duration_s: 30
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.45
boxes:
  - {id: cabinet, center_m: [1.0, 0.6], size_m: [1.2, 0.6, 1.1], rgb: [120, 120, 130]}
  - {id: crate, center_m: [7.2, 5.2], size_m: [0.8, 0.8, 0.7], rgb: [150, 110, 70]}
intruders:
  - id: p1
    path_m: [[0.6, 3.0], [3.0, 4.5], [6.0, 4.2], [6.8, 2.0], [4.0, 1.2], [1.5, 1.8], [2.6, 3.2], [5.0, 3.0], [6.2, 1.0]]
    speed_mps: 1.3
    start_s: 1.0
    stops: [{waypoint: 2, duration_s: 3.0}]
    colours_rgb: [[40, 60, 140], [200, 40, 40], [230, 200, 40]]
    voice: {text: "Is anybody here? I am looking for the server room.", voice: "en", start_s: 9.0}
    footsteps: true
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
