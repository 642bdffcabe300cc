name: robot_pursuit
description: >
  An intruder enters and walks to the far corner; the robot is sent after him and looks at him with its
  own omnidirectional camera. The robot script is used for offline rendering; live runs follow the robot
  agent's commands.
duration_s: 40
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
  wall_height_m: 2.8
  rt60_s: 0.45
boxes:
  - {id: cabinet, center_m: [1.0, 0.6], size_m: [1.2, 0.6, 1.1], rgb: [120, 120, 130]}
  - {id: crate, center_m: [4.0, 4.2], size_m: [0.8, 0.8, 0.9], rgb: [150, 110, 70]}
intruders:
  - id: p1
    path_m: [[0.6, 2.5], [3.0, 2.8], [5.8, 3.4], [7.0, 5.0]]
    speed_mps: 1.2
    start_s: 2.0
    stops: [{waypoint: 3, duration_s: 20.0}]
    colours_rgb: [[40, 60, 140], [200, 40, 40], [230, 200, 40]]
    voice: {text: "What is that machine doing?", voice: "en", start_s: 16.0}
robot:
  id: robot
  home: {x_m: 7.2, y_m: 0.8, heading_rad: 1.5708}
  camera_id: robot_cam
  script:
    - {t_s: 0.0, x_m: 7.2, y_m: 0.8, heading_rad: 1.5708}
    - {t_s: 6.0, x_m: 7.2, y_m: 0.8, heading_rad: 1.5708}
    - {t_s: 10.0, x_m: 6.8, y_m: 2.2, heading_rad: 1.9}
    - {t_s: 14.0, x_m: 6.4, y_m: 3.5, heading_rad: 1.3}
    - {t_s: 18.0, x_m: 6.2, y_m: 4.0, heading_rad: 0.9}
    - {t_s: 40.0, x_m: 6.2, y_m: 4.0, heading_rad: 0.9}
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
