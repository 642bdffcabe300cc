# dps router --config deploy/router.yaml
# The site's Zenoh router. Agents on other machines connect to tcp/<this host>:7447.
bus:
  mode: router
  listen: ["tcp/0.0.0.0:7447"]
  multicast_scouting: false
log_level: INFO
