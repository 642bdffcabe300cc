# dps monitor --config deploy/monitor.yaml
# Every field: fusion_server/monitor/server.py MonitorConfig (plus the NodeConfig fields of common/node.py).
agent_id: monitor                 # bus id; the robot accepts commands from the senders it allows (default monitor)
site_file: site.yaml              # site (dps/<site>/...), the router, NTP servers, PKI
bind: 127.0.0.1                   # this machine only (another address: add it to allowed_hosts)
port: 8080
tls: self_signed                  # HTTPS with a certificate made in work_dir (or tls: {cert: FILE, key: FILE})
site_plan: agents/sim/scenarios/robot_pursuit.yaml   # walls, boxes, sensors, robot home drawn on the map
robot_id: robot                   # commands go to dps/<site>/robot/<robot_id>/cmd
# named accounts: dps monitor user add alice --role operator --users deploy/monitor_users.json
users_file: monitor_users.json    # next to this file; argon2id hashes, mode 0600
command_log: monitor_audit.jsonl  # the audit log: every command (who, when, what), every refusal, every result
history_file: monitor_events.sqlite  # every timeline event on disk: shown after a reload or a restart (History)
recordings_dir: recordings        # where `dps record --out recordings` writes: each event links to its recording
patrol_waypoints_m: [[1.5, 1.5], [6.5, 1.5], [6.5, 4.5], [1.5, 4.5]]
nudge_step_m: 0.5
trail_len: 150
track_timeout_s: 10.0
