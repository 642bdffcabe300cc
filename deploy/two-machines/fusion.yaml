# Host A: the fusion server, next to the router (dps fusion run --config deploy/two-machines/fusion.yaml)
agent_id: fusion
site: warehouse
bus:
  mode: client
  connect: ["tls/127.0.0.1:7447"]
  tls: {ca: /etc/dps/pki/ca.crt, cert: /etc/dps/pki/fusion.crt, key: /etc/dps/pki/fusion.key}
clock: {servers: ["10.0.0.1:123"], interval_s: 64}
tracker: {motion: imm, window_s: 3.0}
