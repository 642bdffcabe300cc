# Static vision agent (dps vision run --config deploy/vision.yaml), here on the simulator's camera.
agent_id: cam1
site_file: site.yaml                                      # site, router, NTP servers, PKI
source: {type: sim, scenario: one_intruder, sensor: cam1, seed: 0}
# source: {type: video, path: run.avi, fps: 15}          # with calibration: CALIB.yaml (dps vision calibrate)
# source: {type: live, device: 0}                        # or rtsp://camera/stream
detect: {background: {alpha: 0.005, c: 3.0}}
monitor_period_s: 1.0
