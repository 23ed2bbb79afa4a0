"""`agv`: the one command line of agv-stack.

    agv sil run [SCENARIO] [--seed N] [--out DIR] [--zenoh-listen ENDPOINT]
    agv layout render LAYOUT [--out PNG]
    agv fleet serve --config FILE
    agv fleet submit --from NODE --to NODE [--connect ENDPOINT]
    agv fleet list | status [--connect ENDPOINT]
    agv fleet station [NODE --broken [--reason TEXT] | NODE --repaired] [--connect ENDPOINT]
    agv eval dispatch [--instances N] [--tasks N] [--jobs N]
    agv train dispatch [--episodes N] [--seed S] [--out models/id3qn_dispatch.pt]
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
    station = fleet.add_parser("station", help="mark a station or machine (a task node) broken or repaired; "
                               "without arguments, list the broken ones")
    station.add_argument("node", nargs="?", help="the node a task picks or drops at")
    mark = station.add_mutually_exclusive_group()
    mark.add_argument("--broken", action="store_true", help="it gets no new work until repaired")
    mark.add_argument("--repaired", action="store_true")
    station.add_argument("--reason", default="", help="why it is broken (kept with the mark)")
    for p in (submit, fleet.choices["list"], fleet.choices["status"], station):
        p.add_argument("--connect", type=_endpoint, default=DEFAULT_FLEET_ENDPOINT, help="the daemon's endpoint")
        p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the daemon's answer")
    evaluate = commands.add_parser("eval", help="evaluations that write BENCHMARKS.md").add_subparsers(
        dest="eval_command", required=True)
    dispatch = evaluate.add_parser("dispatch", help="seed 000's Tables 6-7: dispatch strategies on the shop-floor DES")
    dispatch.add_argument("--instances", type=int, default=10, help="instances per scenario (default 10)")
    dispatch.add_argument("--tasks", type=int, default=500, help="tasks per instance (default 500)")
    dispatch.add_argument("--jobs", type=int, default=2, help="worker processes over instances (default 2)")
    dispatch.add_argument("--json", type=Path, default=Path("bench/results/dispatch_eval.json"), help="raw results")
    dispatch.add_argument("--no-benchmarks-md", action="store_true", help="do not rewrite BENCHMARKS.md")
    dispatch.add_argument("--id3qn", type=Path, default=Path("models/id3qn_dispatch.pt"),
                          help="ID3QN weights evaluated (its card's evaluation section is rewritten too)")
    training = commands.add_parser("train", help="train learned components").add_subparsers(
        dest="train_command", required=True)
    tdispatch = training.add_parser("dispatch", help="train the ID3QN dispatcher on the shop-floor DES")
    tdispatch.add_argument("--episodes", type=int, default=150, help="episodes of --tasks tasks (default 150)")
    tdispatch.add_argument("--seed", type=int, default=0)
    tdispatch.add_argument("--tasks", type=int, default=500, help="tasks per episode (default 500)")
    tdispatch.add_argument("--out", type=Path, default=Path("models/id3qn_dispatch.pt"), help="weights to write")
    tdispatch.add_argument("--validate-every", type=int, default=10, help="episodes between validations and "
                           "checkpoints (default 10; the best validated policy is written)")
    tdispatch.add_argument("--checkpoints", type=Path, default=Path("runs/id3qn_dispatch"), help="checkpoint folder")
    tdispatch.add_argument("--figure", type=Path, default=Path("docs/figures/id3qn_learning_curve.png"))
    return parser


def _train_dispatch(args: argparse.Namespace) -> int:
    import torch

    from fleet_manager.dispatch import id3qn

    command = f"agv train dispatch --episodes {args.episodes} --seed {args.seed} --tasks {args.tasks} --out {args.out}"
    torch.set_num_threads(1)  # the 2 cores: one for the DES and the learner, one for the rest

    def progress(log: id3qn.EpisodeLog) -> None:
        print(f"  episode {log.episode}/{args.episodes} (q {log.q}, lambda {log.lambda_s:.0f}) return "
              f"{log.episode_return:8.1f} tardiness {log.mean_tardiness_s:7.2f} s eps {log.epsilon:.2f}", flush=True)

    def checkpoint(episode: int, net: id3qn.DuelingQNet) -> None:
        path = args.checkpoints / f"episode_{episode:04d}.pt"
        id3qn.save_weights(net, path, {"episode": episode, "seed": args.seed})
        print(f"  checkpoint {path}", flush=True)

    result = id3qn.train(args.episodes, args.seed, args.tasks, validate_every=args.validate_every,
                         checkpoint=checkpoint, progress=progress)
    for episode, score in result.validation:
        print(f"  validation after episode {episode}: mean tardiness {score:.2f} s")
    id3qn.save_weights(result.net, args.out, {"command": command, "seed": args.seed, "episodes": args.episodes,
                                              "best_episode": result.best_episode, "wall_s": result.wall_s,
                                              "steps": result.steps, "hyper": result.hyper})
    card = id3qn.write_card(args.out.with_suffix(".md"), result, command, args.seed, args.episodes, args.tasks)
    figure = id3qn.plot_learning_curve(result, args.figure)
    print(f"wrote {args.out} (episode {result.best_episode}), {card}, {figure}; wall time {result.wall_s:.0f} s")
    return 0


def _eval_dispatch(args: argparse.Namespace) -> int:
    import time

    from fleet_manager.dispatch.evaluate import format_tables, run_table, summarize
    from fleet_manager.dispatch.id3qn import update_card_evaluation
    from tools.benchmarks_md import write_section

    command = f"agv eval dispatch --instances {args.instances} --tasks {args.tasks} --jobs {args.jobs}"
    t0 = time.perf_counter()
    results = run_table(args.instances, args.tasks, args.jobs,
                        lambda done, total: print(f"  instance {done}/{total}", end="\r", flush=True),
                        id3qn_weights=args.id3qn)
    wall_s = time.perf_counter() - t0
    rows = summarize(results)
    tables = format_tables(rows)
    print(f"\n{tables}\nwall time {wall_s:.1f} s ({args.jobs} job(s))")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"command": command, "wall_s": wall_s, "instances": args.instances,
                                     "tasks": args.tasks, "jobs": args.jobs, "scenarios": rows}, indent=1))
    if not args.no_benchmarks_md:
        body = "\n".join([
            f"Command: `.venv/bin/{command}` (wall time {wall_s:.1f} s on this machine; raw: `{args.json}`).",
            "Discrete-event model of seed 000's shop floor (`fleet_manager/dispatch/`; docs/decisions.md, 'Dispatch",
            "model of seed 000', for what the paper leaves open: layout, df = 3, initial SoC). Mean and std over the",
            f"{args.instances} instances of {args.tasks} tasks; each strategy runs on the same tasks. ID3QN runs",
            f"the shipped weights `{args.id3qn}` (card: `{args.id3qn.with_suffix('.md')}`; decision 43), greedy,",
            "no training here. The paper's figures come from its Unity twin (A* paths, collision",
            "avoidance, PID motion): compare the ordering of the strategies, not the values.",
            "", tables])
        print(f"updated {write_section('dispatch-eval', 'Dispatch strategies (seed 000, Tables 6-7)', body)}")
    card_body = f"Command: `.venv/bin/{command}` (wall time {wall_s:.1f} s), from BENCHMARKS.md:\n\n{tables}"
    if args.instances == 10 and args.tasks == 500 and update_card_evaluation(args.id3qn.with_suffix(".md"), card_body):
        print(f"updated {args.id3qn.with_suffix('.md')}")
    return 0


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
    if args.fleet_command == "station":
        if (args.node is None) == (args.broken or args.repaired):
            print("agv fleet station: give a NODE with --broken or --repaired, or nothing to list", file=sys.stderr)
            return 2
        broken = None if args.node is None else bool(args.broken)
        reply = daemon.stations_remote(args.connect, args.node, broken, args.reason, timeout_s=args.timeout)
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
        if args.command == "eval":
            return _eval_dispatch(args)
        if args.command == "train":
            return _train_dispatch(args)
        return _fleet(args)
    except ConfigError as exc:
        print(f"agv: {exc}", file=sys.stderr)
        return 2
    except TimeoutError as exc:
        print(f"agv: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
