# dps monitor --config deploy/monitor.yaml
# Every field: fusion_server/monitor/server.py MonitorConfig (plus the NodeConfig fields of common/node.py).
agent_id: monitor                 # bus id; the robot accepts commands from the senders it allows (default monitor)
site: lab                         # dps/<site>/...
bus:
  mode: client
  connect: ["tcp/127.0.0.1:7447"] # the site's router (dps router)
bind: 127.0.0.1                   # this machine only; put a TLS reverse proxy in front to serve other machines
port: 8080
site_plan: agents/sim/scenarios/robot_pursuit.yaml   # walls, boxes, sensors, robot home drawn on the map
robot_id: robot                   # commands go to dps/<site>/robot/<robot_id>/cmd
operators:                        # only these can command the robot (token = X-DPS-Token header / login field)
  - {name: alice, token: "change-me-alice-0001"}
command_log: monitor_commands.jsonl   # every command (operator, client address) and every refusal
patrol_waypoints_m: [[1.5, 1.5], [6.5, 1.5], [6.5, 4.5], [1.5, 4.5]]
nudge_step_m: 0.5
trail_len: 150
track_timeout_s: 10.0
