"""``fleet pioneer-sim``: its subcommand table and entry point (wired in by fleet/cli.py)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from schemas.config import Scenario


def add_pioneer_sim_parser(sub: argparse._SubParsersAction, epilog: str) -> None:
    """Add ``fleet pioneer-sim SCENARIO [--port P] [--seed N] [--duration S]``."""
    ps = sub.add_parser("pioneer-sim", epilog=epilog,
                        help="serve the simulated robots over ARCOS (one TCP port per robot), like MobileSim")
    ps.add_argument("scenario", help="scenario TOML file (robots, start poses, obstacles, limits, sonar)")
    ps.add_argument("--port", type=int, default=8101,
                    help="port of the first robot, port+i for the i-th (0: free ports, printed) (default: %(default)s)")
    ps.add_argument("--seed", type=int, default=None, help="override the scenario's seed (sonar noise)")
    ps.add_argument("--duration", type=float, default=0.0, metavar="S",
                    help="exit after S seconds (default: run until Ctrl-C)")
    ps.add_argument("--odom-error-mode", choices=("none", "random_init", "random_each_update", "constant"),
                    default=None, help="every robot's odometry error mode, as MobileSim's option (bounds: the "
                    "scenario's [odometry], else MobileSim's 0.0075); default: the scenario's, else none")
    # Test hook, hidden from --help: cut robot ID's link once, S seconds after its first session opened.
    ps.add_argument("--drop-link", action="append", default=[], metavar="ID=S", help=argparse.SUPPRESS)
    ps.set_defaults(func=cmd_pioneer_sim)


def with_odometry_mode(scn: Scenario, mode: str) -> Scenario:
    """``scn`` with every robot's odometry error mode set to ``mode`` (their bounds kept)."""
    import msgspec
    from msgspec import UnsetType

    from schemas.config import OdometryModel

    base = scn.odometry if not isinstance(scn.odometry, UnsetType) else OdometryModel()
    robots = tuple(r if isinstance(r.odometry, UnsetType) else msgspec.structs.replace(
        r, odometry=msgspec.structs.replace(r.odometry, mode=mode)) for r in scn.robots)
    return msgspec.structs.replace(scn, odometry=msgspec.structs.replace(base, mode=mode), robots=robots)


def cmd_pioneer_sim(a: argparse.Namespace) -> int:
    """Serve every robot of the scenario until Ctrl-C or --duration; prints the ports first."""
    from arcos.pioneer_sim import PioneerSim
    from arcos.sim_server import HOST, SimServer, parse_drops
    from schemas.config import load_scenario
    from transport.bus import StopFlag

    scn = load_scenario(a.scenario)
    if a.odom_error_mode is not None:
        scn = with_odometry_mode(scn, a.odom_error_mode)
    sim = PioneerSim(scn, scn.seed if a.seed is None else a.seed)
    server = SimServer(sim, a.port, parse_drops(a.drop_link, sim.robot_ids))
    ports = server.open()
    stop = StopFlag()
    try:
        print(f"pioneer-sim: {scn.name}: {len(ports)} robots on {HOST}, a SIP every {scn.dt_s * 1000:.0f} ms; "
              "Ctrl-C to stop")
        for rid, port in zip(sim.robot_ids, ports, strict=True):
            print(f"  robot {rid}: tcp://{HOST}:{port}")
        print("  drive them with: --backend arcos " + " ".join(
            f"--robot {rid}=tcp://{HOST}:{port}" for rid, port in zip(sim.robot_ids, ports, strict=True)), flush=True)
        server.serve(lambda: bool(stop), a.duration)
    finally:
        server.close()
    return 0
