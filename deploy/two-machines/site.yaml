# The site file of the two-machine example: every process's config names it (site_file: site.yaml).
site: warehouse
connect: ["tls/10.0.0.1:7447"]     # host A's router (its certificate names 10.0.0.1: dps pki issue router --host)
listen: ["tls/0.0.0.0:7447"]       # where host A's router listens
ntp_servers: ["10.0.0.1:123"]      # the site's NTP server (host A)
pki: /etc/dps/pki                  # each process joins with /etc/dps/pki/<agent_id>.crt; the router builds its ACL
