name: occluded_boxes
description: >
  An intruder walks behind a tall pile of boxes that hides him from the camera for several seconds;
  his footsteps and voice (audio) carry the track.
duration_s: 25
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.45
boxes:
  - {id: pile_a, center_m: [3.6, 3.2], size_m: [0.9, 0.8, 2.1], rgb: [150, 110, 70]}
  - {id: pile_b, center_m: [3.6, 4.1], size_m: [0.9, 0.8, 2.0], rgb: [140, 100, 60]}
  - {id: pile_c, center_m: [3.6, 2.3], size_m: [0.9, 0.8, 1.9], rgb: [160, 120, 80]}
intruders:
  - id: p1
    path_m: [[2.4, 0.6], [2.5, 2.3], [2.6, 4.3], [2.4, 5.5], [5.0, 5.5], [6.8, 4.8]]
    speed_mps: 1.0
    start_s: 1.0
    stops: [{waypoint: 2, duration_s: 4.0}]
    colours_rgb: [[120, 80, 40], [240, 140, 20], [120, 40, 150]]
    voice: {text: "Nobody will see me back here.", voice: "en", start_s: 5.0, repeat_s: 8.0}
    footsteps: true
robot:
  id: robot
  home: {x_m: 7.2, y_m: 0.8, heading_rad: 3.14159}
sensors:
  arrays:
    - {id: array1, x_m: 1.0, y_m: 3.0, heading_rad: 0.0, height_m: 1.2, n_mics: 32, diameter_m: 0.30}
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
