# The site file: what every process of this site shares (common/site_file.py). Each process config names it with
# `site_file: site.yaml` and adds only its own part; a key the process states itself wins.
site: lab                                  # every key is dps/lab/...
connect: ["tcp/127.0.0.1:7447"]            # the site's router (dps router --config deploy/router.yaml)
listen: ["tcp/0.0.0.0:7447"]               # where that router listens
ntp_servers: ["127.0.0.1:123"]             # capture times are NTP-corrected against these
# pki: /etc/dps/pki                        # the site PKI (dps pki init): TLS with <pki>/<agent_id>.crt, ACL at the router
