name: two_crossing
description: Two intruders cross paths in the middle of the room; a radio plays in a corner.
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
    path_m: [[0.7, 2.0], [7.2, 4.5], [5.0, 5.4], [1.2, 4.6]]
    speed_mps: 1.3
    start_s: 1.0
    colours_rgb: [[40, 60, 140], [200, 40, 40], [230, 200, 40]]
    voice: {text: "Go left, I will check the desk.", voice: "en", start_s: 3.0}
  - id: p2
    path_m: [[3.0, 5.5], [4.6, 0.6], [7.3, 0.7], [7.3, 2.4], [3.0, 2.2]]
    speed_mps: 1.2
    start_s: 2.4
    colours_rgb: [[35, 35, 35], [40, 150, 60], [235, 235, 235]]
    voice: {text: "All right, meet me at the door.", voice: "en+f3", start_s: 8.0}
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
acoustics:
  background_snr_db: 25.0
  interferer: {kind: tone, x_m: 7.6, y_m: 0.4, z_m: 0.8, level_db: 45.0, start_s: 0.0}
