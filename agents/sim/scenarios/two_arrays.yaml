name: two_arrays
description: Two acoustic arrays 4.5 m apart; one intruder walks a loop, talking and stepping, through the room between them.
duration_s: 30
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.45
boxes:
  - {id: cabinet, center_m: [3.0, 0.4], size_m: [1.2, 0.6, 1.1], rgb: [120, 120, 130]}
  - {id: crate, center_m: [7.2, 5.2], size_m: [0.8, 0.8, 0.7], rgb: [150, 110, 70]}
intruders:
  - id: p1
    path_m: [[0.8, 4.8], [4.0, 5.0], [6.8, 4.0], [6.6, 1.4], [4.0, 1.0], [1.6, 1.4], [2.4, 2.6], [5.2, 3.4]]
    speed_mps: 1.0
    start_s: 1.0
    stops: [{waypoint: 3, duration_s: 2.0}]
    colours_rgb: [[40, 60, 140], [200, 40, 40], [230, 200, 40]]
    voice: {text: "Is anybody here? I am looking for the server room. Hello? Where is the server room?", voice: "en", start_s: 2.0, repeat_s: 7.0}
    footsteps: true
robot:
  id: robot
  home: {x_m: 0.6, y_m: 0.6, heading_rad: 0.0}
sensors:
  arrays:
    - {id: array1, x_m: 2.0, y_m: 3.0, heading_rad: 0.0, height_m: 1.2, n_mics: 32, diameter_m: 0.30}
    - {id: array2, x_m: 6.5, y_m: 3.0, heading_rad: 3.14159, height_m: 1.2, n_mics: 32, diameter_m: 0.30}
  cameras:
    - id: cam1
      fps: 15
      noise_sigma: 2.5
      model: {xi: 0.9, gamma_x: 230, gamma_y: 230, cx: 319.5, cy: 239.5, width_px: 640, height_px: 480,
              rim_radius_px: 235, inner_radius_px: 12, x_m: 4.0, y_m: 3.0, height_m: 2.4, yaw_rad: 0.0}
lighting: {gain: 1.0, drift_amplitude: 0.08, drift_period_s: 40.0, gradient_amplitude: 0.05}
acoustics: {background_snr_db: 25.0}
