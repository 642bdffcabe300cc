# dps router --config deploy/router.yaml
# The site's Zenoh router. Agents on other machines connect to tcp/<this host>:7447.
site_file: site.yaml     # the site, where to listen (listen:), and with pki: TLS and the access control
bus: {mode: router}
log_level: INFO
