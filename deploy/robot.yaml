# Robot agent config (RobotConfig): dps robot run --config deploy/robot.yaml
agent_id: robot            # also the robot id of dps/<site>/robot/<id>/cmd and /reply
site_file: site.yaml       # site, router, NTP servers, PKI
source: {type: sim, scenario: robot_pursuit, seed: 0, t0_unix: null, speed: 1.0, sensor: robot_cam}
drive: {max_speed_mps: 0.8, max_accel_mps2: 0.8, slip_mean: 0.02, slip_std: 0.02, seed: 0}
planner: {resolution_m: 0.1, robot_radius_m: 0.25, margin_m: 0.15}
behaviour: {max_speed_mps: 0.6, brake_accel_mps2: 0.6, standoff_m: 1.5, stale_stop_s: 1.0}
commands: {allowed_senders: [monitor, fusion]}
voice: {authorized: [alice], speaker_db: null}
control_rate_hz: 20
publish_rate_hz: 10
