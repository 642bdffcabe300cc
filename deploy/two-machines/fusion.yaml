# Host A: the fusion server, next to the router (dps fusion run --config deploy/two-machines/fusion.yaml)
agent_id: fusion
site_file: site.yaml        # the site, host A's router, NTP, certificates (/etc/dps/pki/fusion.crt)
tracker: {motion: imm, window_s: 3.0}
