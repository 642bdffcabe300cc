name: two_people
description: Two people of different colours standing close together in front of the robot (robot tests).
duration_s: 60
site: lab
room:
  polygon_m: [[0, 0], [8, 0], [8, 6], [0, 6]]
boxes:
  - {id: crate, center_m: [4.0, 4.6], size_m: [0.8, 0.8, 0.9], rgb: [150, 110, 70]}
intruders:
  - id: p1
    path_m: [[5.6, 3.6]]
    start_s: 2.0
    colours_rgb: [[40, 60, 140], [200, 40, 40], [225, 190, 160]]
    voice: {text: "Hello, my name is Alice and I work here.", voice: "en+f3", start_s: 3.0}
  - id: p2
    path_m: [[6.4, 3.6]]
    start_s: 2.0
    colours_rgb: [[70, 70, 70], [40, 150, 60], [215, 180, 150]]
    voice: {text: "I am just looking around, nothing to see.", voice: "en+m3", start_s: 3.0}
robot:
  id: robot
  home: {x_m: 6.0, y_m: 1.2, heading_rad: 1.5708}
  camera_id: robot_cam
sensors:
  cameras:
    - id: cam1
      model: {x_m: 4.0, y_m: 3.0, height_m: 2.4}
lighting: {gain: 1.0, drift_amplitude: 0.08, drift_period_s: 40.0, gradient_amplitude: 0.05}
