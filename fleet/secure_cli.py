"""``fleet secure init``: its subcommand table and entry point (wired in by fleet/cli.py)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_secure_parser(sub: argparse._SubParsersAction, epilog: str) -> None:
    """Add ``fleet secure init SCENARIO -o DIR [--ns NS] [--host H ...] [--force]``."""
    sp = sub.add_parser("secure", help="credentials and access control for a secured fleet", epilog=epilog)
    ssub = sp.add_subparsers(dest="action", required=True, metavar="ACTION")
    si = ssub.add_parser("init", help="make a CA, a certificate, a password and a zenoh config per process role")
    si.add_argument("scenario", help="scenario TOML file (its robots get an agent and a bridge role each)")
    si.add_argument("-o", "--out", required=True, metavar="DIR", help="directory to write (a new one)")
    si.add_argument("--ns", default="fleet/default", help="key namespace the rules cover (default: %(default)s)")
    si.add_argument("--host", action="append", default=[], metavar="HOST",
                    help="a name or address the router is reached at, once per name (127.0.0.1 and localhost "
                         "always): it goes into the router's and the world's certificates")
    si.add_argument("--force", action="store_true", help="replace the credentials already in DIR")
    si.set_defaults(func=cmd_secure_init)


def cmd_secure_init(a: argparse.Namespace) -> int:
    """Write the directory and say what goes where."""
    from fleet.secure import init
    from schemas.config import load_scenario

    scn = load_scenario(a.scenario)
    info = init(scn, Path(a.out), a.ns, tuple(a.host), a.force)
    d = info["dir"]
    print(f"secure: {scn.name}: CA, certificates, passwords and zenoh configs in {d}/ (namespace {a.ns})")
    print(f"  router:  fleet router --listen tls/0.0.0.0:7447 --zenoh-config {d}/router.json5")
    print(f"  world:   fleet world SCENARIO --connect tls/ROUTER:7447 --mode peer --zenoh-config {d}/world.json5")
    for role in info["roles"]:  # type: ignore[attr-defined]
        if role.startswith("agent-"):
            print(f"  {role}: fleet agent --id {role[6:]} --connect tls/ROUTER:7447 --zenoh-config {d}/{role}.json5")
    print(f"  one host: fleet up {a.scenario} --secure {d}")
    print(f"  keep {d}/ca.key off the robots; each host needs ca.pem, its role's .pem, .key and .json5")
    return 0
