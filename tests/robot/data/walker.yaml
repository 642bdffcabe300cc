name: robot_walker
description: One intruder walking slowly back and forth behind a pile of boxes; the robot starts across the room.
duration_s: 300
site: lab
room:
  polygon_m: [[0, 0], [9, 0], [9, 6], [0, 6]]
boxes:
  - {id: pile, center_m: [4.5, 2.2], size_m: [1.0, 2.6, 1.6], rgb: [150, 110, 70]}
intruders:
  - id: p1
    path_m: [[7.5, 1.5], [7.5, 4.8], [7.5, 1.5], [7.5, 4.8], [7.5, 1.5], [7.5, 4.8], [7.5, 1.5], [7.5, 4.8]]
    speed_mps: 0.3
    start_s: 0.0
    colours_rgb: [[40, 60, 140], [200, 40, 40], [225, 190, 160]]
robot:
  id: robot
  home: {x_m: 1.2, y_m: 1.2, heading_rad: 0.0}
  camera_id: robot_cam
sensors:
  cameras:
    - id: cam1
      model: {x_m: 4.5, y_m: 3.0, height_m: 2.4}
