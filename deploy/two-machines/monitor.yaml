# Host A: the monitoring station (dps monitor --config deploy/two-machines/monitor.yaml)
agent_id: monitor
site: warehouse
bus:
  mode: client
  connect: ["tls/127.0.0.1:7447"]
  tls: {ca: /etc/dps/pki/ca.crt, cert: /etc/dps/pki/monitor.crt, key: /etc/dps/pki/monitor.key}
clock: {servers: ["10.0.0.1:123"]}
bind: 127.0.0.1              # serve other machines through a TLS reverse proxy, not by binding 0.0.0.0
port: 8080
site_plan: agents/sim/scenarios/robot_pursuit.yaml
operators:
  - {name: guard1, token: "replace-with-a-long-random-token"}
