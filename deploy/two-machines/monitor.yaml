# Host A: the monitoring station (dps monitor --config deploy/two-machines/monitor.yaml)
agent_id: monitor
site_file: site.yaml         # the site, host A's router, NTP, certificates (/etc/dps/pki/monitor.crt)
bind: 10.0.0.1               # the guards' network; the page checks Host and Origin against it (and allowed_hosts)
port: 8443
tls: {cert: /etc/dps/pki/monitor-https.crt, key: /etc/dps/pki/monitor-https.key}  # or: tls: self_signed
site_plan: agents/sim/scenarios/robot_pursuit.yaml
# named accounts (dps monitor user add guard1 --role operator --users /etc/dps/monitor_users.json)
users_file: /etc/dps/monitor_users.json
