"""``dps pki ...``: the site CA and one certificate per process (see common/pki.py for the directory layout).

::

    dps pki init DIR                                   # the site CA: DIR/ca.crt, DIR/ca.key (0600)
    dps pki issue router --role router --host 10.0.0.1 --dir DIR
    dps pki issue cam1 --role vision --dir DIR         # DIR/cam1.crt, DIR/cam1.key (0600), roster updated
    dps pki roles                                      # what each role may publish and subscribe
    dps pki acl --roster DIR/roster.yaml --site SITE   # the router's access_control, for zenohd
"""

from __future__ import annotations

import argparse


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("pki", help="site CA and per-process certificates (TLS and access control on the bus)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(_parser=p)
    sub = p.add_subparsers(dest="pki_command", metavar="SUBCOMMAND")

    init = sub.add_parser("init", help="create the site CA in DIR",
                          description="Create the site CA: DIR/ca.crt (copy it to every machine) and DIR/ca.key "
                                      "(0600: keep it on the machine that issues certificates).")
    init.add_argument("dir", help="PKI directory (created 0700)")
    init.add_argument("--org", default="DPS site", help="organization name in the certificates")
    init.add_argument("--days", type=int, default=3650, help="CA validity, days")
    init.add_argument("--force", action="store_true", help="replace an existing CA (every certificate it issued "
                      "stops working)")
    init.set_defaults(func=_init)

    issue = sub.add_parser("issue", help="issue a certificate for one process",
                           description="Issue DIR/NAME.crt and DIR/NAME.key (0600) with common name NAME (the "
                                       "process's agent id) and record its roles in DIR/roster.yaml, from which "
                                       "the router builds its access control.")
    issue.add_argument("name", help="certificate common name = the process's agent_id (router: 'router')")
    issue.add_argument("--role", action="append", required=True, dest="roles",
                       help="role (repeatable): acoustic, vision, robot, fusion, monitor, operator, sim, router")
    issue.add_argument("--dir", required=True, help="PKI directory made by 'dps pki init'")
    issue.add_argument("--host", action="append", default=[], dest="hosts",
                       help="DNS name or IP the holder is reached at (a router: the host in tls/<host>:7447; "
                            "localhost and 127.0.0.1 are added for a router)")
    issue.add_argument("--days", type=int, default=825, help="validity, days")
    issue.set_defaults(func=_issue)

    acl_p = sub.add_parser("acl", help="print the router's Zenoh access_control section (JSON, for zenohd)",
                           description="The access_control section dps router --pki builds, for a config of the "
                                       "official zenohd (insert it next to transport/link/tls).")
    acl_p.add_argument("--roster", required=True, help="roster.yaml of the site PKI")
    acl_p.add_argument("--site", required=True, help="site id (keys dps/<site>/...)")
    acl_p.set_defaults(func=_acl)

    roles = sub.add_parser("roles", help="print what each role may publish and subscribe",
                           description="The role table the router enforces (common/acl.py).")
    roles.set_defaults(func=_roles)


def _init(args) -> int:
    from common import pki

    try:
        ca = pki.init(args.dir, org=args.org, days=args.days, force=args.force)
    except pki.PkiError as e:
        print(f"dps pki init: {e}")
        return 2
    print(f"site CA written: {ca} (public) and {ca.with_name(pki.CA_KEY)} (private, 0600)")
    return 0


def _issue(args) -> int:
    from common import acl, pki

    try:
        out = pki.issue(args.dir, args.name, args.roles, hosts=args.hosts, days=args.days,
                        known_roles=set(acl.ROLES))
    except (pki.PkiError, ValueError) as e:
        print(f"dps pki issue: {e}")
        return 2
    print(f"{out.name} ({', '.join(out.roles)}): {out.cert} and {out.key} (private, 0600); roster updated")
    return 0


def _acl(args) -> int:
    import json

    from common import acl, pki

    try:
        rules = acl.zenoh_access_control(args.site, pki.load_roster(args.roster))
    except (pki.PkiError, ValueError) as e:
        print(f"dps pki acl: {e}")
        return 2
    print(json.dumps(rules, indent=2))
    return 0


def _roles(args) -> int:
    from common import acl

    for role, pub, sub in acl.table():
        print(f"{role}\n  publishes:  {pub}\n  subscribes: {sub}")
    return 0
