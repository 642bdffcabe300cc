# Host B: the static vision agent on a live camera, connecting to host A's router.
agent_id: cam1
site_file: site.yaml       # the site, host A's router, NTP, certificates (/etc/dps/pki/cam1.crt)
source: {type: live, device: 0}
calibration: deploy/two-machines/calibration-cam1.yaml   # an example: dps vision calibrate POINTS.json --out ... writes yours
detect: {background: {alpha: 0.005, c: 3.0}}
