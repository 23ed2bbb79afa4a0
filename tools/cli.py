"""`agv`: the one command line of agv-stack.

    agv sil run [SCENARIO] [--seed N] [--out DIR] [--zenoh-listen ENDPOINT]
    agv layout render LAYOUT [--out PNG]
    agv fleet serve --config FILE
    agv fleet submit --from NODE --to NODE [--connect ENDPOINT]
    agv fleet list | status [--connect ENDPOINT]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from interfaces.config_loading import ConfigError
from interfaces.zenoh_transport import check_endpoint

DEFAULT_FLEET_ENDPOINT = "tcp/127.0.0.1:7447"


def _endpoint(value: str) -> str:
    try:
        return check_endpoint(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="agv", description="agv-stack: Mecanum AGV controller stack and benches")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    commands = parser.add_subparsers(dest="command", required=True)

    sil = commands.add_parser("sil", help="software-in-the-loop benches").add_subparsers(dest="sil_command",
                                                                                          required=True)
    run = sil.add_parser("run", help="run a lockstep SIL scenario (the embedded default if none is given)")
    run.add_argument("scenario", nargs="?", type=Path, help="scenario YAML (default: hil/scenarios/default.yaml)")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--out", type=Path, help="run folder (default: runs/<scenario>-<time>)")
    run.add_argument("--zenoh-listen", type=_endpoint, action="append", default=[], metavar="ENDPOINT",
                     help="also listen here (tcp/127.0.0.1:PORT) so an observer can join the run's Zenoh traffic")
    run.add_argument("--quiet", action="store_true", help="no progress lines")

    layout = commands.add_parser("layout", help="warehouse layout files").add_subparsers(dest="layout_command",
                                                                                         required=True)
    render = layout.add_parser("render", help="draw a layout (floor, obstacles, friction zones, graph, markers)")
    render.add_argument("layout", help="a layout name in hil/layouts/ (warehouse_a) or a path to a layout file")
    render.add_argument("--out", type=Path, help="PNG to write (default: <name>.png in the current directory)")

    fleet = commands.add_parser("fleet", help="the fleet manager daemon and its clients").add_subparsers(
        dest="fleet_command", required=True)
    serve = fleet.add_parser("serve", help="run the fleet manager daemon")
    serve.add_argument("--config", type=Path, required=True, help="daemon YAML (see fleet_manager/fleet.example.yaml)")
    submit = fleet.add_parser("submit", help="submit a transport task to a running daemon")
    submit.add_argument("--from", dest="from_node", required=True)
    submit.add_argument("--to", dest="to_node", required=True)
    for name, text in (("list", "list the daemon's tasks"), ("status", "list the vehicles the daemon sees")):
        fleet.add_parser(name, help=text)
    for p in (submit, fleet.choices["list"], fleet.choices["status"]):
        p.add_argument("--connect", type=_endpoint, default=DEFAULT_FLEET_ENDPOINT, help="the daemon's endpoint")
        p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the daemon's answer")
    return parser


def _sil_run(args: argparse.Namespace) -> int:
    from hil.report import summary_table, write_run_folder
    from hil.scenario import DEFAULT_SCENARIO, load_scenario
    from hil.sil_bench import SilBench

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO)
    out = args.out or Path("runs") / f"{scenario.name}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    if (out / "fleet.sqlite").exists():
        # The fleet manager would take over that run's tasks as its own: refuse rather than mix two runs.
        print(f"agv sil run: {out} already holds a run (fleet.sqlite); choose another --out", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    print(f"agv sil run: scenario '{scenario.name}' ({len(scenario.agvs)} AGVs, {len(scenario.tasks)} tasks), "
          f"seed {scenario.seed if args.seed is None else args.seed}, limit {scenario.time_limit_s:.0f} s sim")
    bench = SilBench(scenario, seed=args.seed, db_path=out / "fleet.sqlite", zenoh_listen=tuple(args.zenoh_listen))
    if args.zenoh_listen:
        print(f"  Zenoh traffic of this run is reachable at {', '.join(args.zenoh_listen)}")
    try:
        def progress(t_s: float, done: int, total: int) -> None:
            if not args.quiet:
                print(f"  t = {t_s:6.1f} s sim   tasks {done}/{total}", flush=True)
        bench.run(progress)
        summary = bench.summary()
        written = write_run_folder(bench, summary, out)
    finally:
        bench.close()
    print(summary_table(summary))
    print(f"run folder: {out}  ({', '.join(p.name for p in written)})")
    ok = summary["tasks_done"] == summary["tasks_total"] and summary["collisions"] == 0
    return 0 if ok else 1


def _layout_render(args: argparse.Namespace) -> int:
    from hil.layout_map import render_layout
    from hil.scenario import resolve_layout
    from interfaces.layout import load_layout

    path = resolve_layout(args.layout)
    layout = load_layout(path)
    out = render_layout(layout, args.out or Path(f"{path.stem}.png"))
    print(f"agv layout render: {layout.name} ({len(layout.nodes)} nodes, {len(layout.edges)} lanes) -> {out}")
    return 0


def _fleet(args: argparse.Namespace) -> int:
    from fleet_manager import daemon

    if args.fleet_command == "serve":
        daemon.run_daemon(daemon.load_daemon_config(args.config))
        return 0
    if args.fleet_command == "submit":
        reply = daemon.submit_task_remote(args.connect, args.from_node, args.to_node, timeout_s=args.timeout)
        print(json.dumps(reply, indent=2))
        return 1 if "error" in reply else 0
    if args.fleet_command == "list":
        rows = daemon.list_tasks_remote(args.connect, timeout_s=args.timeout)
    else:
        rows = daemon.list_vehicles_remote(args.connect, timeout_s=args.timeout)
    print(json.dumps(rows, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    daemon = args.command == "fleet" and args.fleet_command == "serve"  # a daemon reports what it does
    logging.basicConfig(level=logging.INFO if args.verbose or daemon else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "sil":
            return _sil_run(args)
        if args.command == "layout":
            return _layout_render(args)
        return _fleet(args)
    except ConfigError as exc:
        print(f"agv: {exc}", file=sys.stderr)
        return 2
    except TimeoutError as exc:
        print(f"agv: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
