name: head_talkers
description: >
  Three people walk in (from 1 s) and stand near the robot (issue 23, the robot's head). Bob, ahead of the robot
  and in its head camera's view, is silent at first; Ana, 52 deg to the robot's left and outside the camera's view,
  talks from 5 s to 22 s: the head turns to her. Cem, to the right of Bob, moves his lips without a sound (seed
  000's false lip movement) from 6 s to 40 s. Bob talks from 24 s to 36 s. The robot runs with its head (`robot.head`).
duration_s: 45
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.35
intruders:
  - id: ana
    path_m: [[0.6, 1.2], [2.6, 2.6]]
    start_s: 1.0
    colours_rgb: [[40, 60, 140], [200, 40, 40], [230, 200, 40]]
    footsteps: false
    talking: [{start_s: 5.0, end_s: 22.0}]
  - id: bob
    path_m: [[4.1, 5.6], [4.1, 3.3]]
    start_s: 1.0
    colours_rgb: [[60, 60, 60], [40, 150, 60], [210, 170, 140]]
    footsteps: false
    talking: [{start_s: 24.0, end_s: 36.0}]
  - id: cem
    path_m: [[7.4, 3.2], [4.7, 3.2]]
    start_s: 1.5
    colours_rgb: [[90, 70, 40], [60, 90, 200], [200, 160, 120]]
    footsteps: false
    talking: [{start_s: 6.0, end_s: 40.0, lips_only: true}]
robot:
  id: robot
  home: {x_m: 4.0, y_m: 1.5, heading_rad: 1.5708}
  camera_id: robot_cam
  head: {}
sensors:
  arrays:
    - {id: array1, x_m: 6.5, y_m: 4.8, heading_rad: 0.0, height_m: 1.2, n_mics: 32, diameter_m: 0.30}
  cameras:
    - id: cam1
      fps: 15
      noise_sigma: 2.5
      model: {xi: 0.9, gamma_x: 230, gamma_y: 230, cx: 319.5, cy: 239.5, width_px: 640, height_px: 480,
              rim_radius_px: 235, inner_radius_px: 12, x_m: 4.0, y_m: 3.0, height_m: 2.4, yaw_rad: 0.0}
lighting: {gain: 1.0, drift_amplitude: 0.05, drift_period_s: 40.0, gradient_amplitude: 0.05}
acoustics: {background_snr_db: 25.0}
