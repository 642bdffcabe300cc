# Host B: the static vision agent on a live camera, connecting to host A's router.
agent_id: cam1
site: warehouse
bus:
  mode: client
  connect: ["tls/10.0.0.1:7447"]
  tls: {ca: /etc/dps/pki/ca.crt, cert: /etc/dps/pki/cam1.crt, key: /etc/dps/pki/cam1.key}
clock: {servers: ["10.0.0.1:123"]}
source: {type: live, device: 0}
calibration: deploy/two-machines/cam1_calib.yaml   # written by: dps vision calibrate POINTS.json --out ...
detect: {background: {alpha: 0.005, c: 3.0}}
