# An example calibration of host B's camera cam1 (the fields of agents/vision/omnicam.py OmniCameraModel).
# It is NOT your camera: replace it with what `dps vision calibrate POINTS.json --out THIS` writes for yours
# (floor points measured in the site frame and clicked in the image).
xi: 0.9
gamma_x: 230.0
gamma_y: 230.0
cx: 319.5
cy: 239.5
width_px: 640
height_px: 480
rim_radius_px: 235.0
inner_radius_px: 12.0
x_m: 4.0
y_m: 3.0
height_m: 2.6
yaw_rad: 0.0
