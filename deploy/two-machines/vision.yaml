# Host B: the static vision agent on a live camera, connecting to host A's router.
agent_id: cam1
site: warehouse
bus: {mode: client, connect: ["tcp/10.0.0.1:7447"]}
clock: {servers: ["10.0.0.1:123"]}
source: {type: live, device: 0}
calibration: deploy/two-machines/cam1_calib.yaml   # written by: dps vision calibrate POINTS.json --out ...
detect: {background: {alpha: 0.005, c: 3.0}}
