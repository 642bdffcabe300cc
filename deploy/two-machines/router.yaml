# Host A: the site's router, secured (dps router --config deploy/two-machines/router.yaml).
# Listens on TLS only; a peer must present a certificate signed by the site CA (mutual TLS), and the access
# control built from the roster decides, by the certificate's common name, what it may publish and subscribe.
site_file: site.yaml       # the site, listen tls/0.0.0.0:7447, /etc/dps/pki/router.crt, and the access control
bus: {mode: router}        # built from /etc/dps/pki/roster.yaml (written by dps pki issue; this example's: README.md)
log_level: INFO
