# Host A: the site's router, secured (dps router --config deploy/two-machines/router.yaml).
# Listens on TLS only; a peer must present a certificate signed by the site CA (mutual TLS), and the access
# control built from the roster decides, by the certificate's common name, what it may publish and subscribe.
site: warehouse
bus:
  mode: router
  listen: ["tls/0.0.0.0:7447"]
  tls: {ca: /etc/dps/pki/ca.crt, cert: /etc/dps/pki/router.crt, key: /etc/dps/pki/router.key}
access_control:
  roster: /etc/dps/pki/roster.yaml      # written by dps pki issue (this example's: README.md)
log_level: INFO
