"""`agv`: the one command line of agv-stack.

    agv sil run [SCENARIO] [--seed N] [--out DIR] [--zenoh-listen ENDPOINT] [--mcap FILE]
    agv profile RUN [RUN.mcap ...] [--json FILE] [--plots DIR] [--plot-prefix P] [--from-s S]
    agv profile compare A B [--max-regression 10%] [--min-delta-us N]
    agv log export FILE.mcap --out DIR
    agv layout render LAYOUT [--out PNG]
    agv fleet serve --config FILE
    agv fleet submit --from NODE --to NODE [--hazardous] [--connect ENDPOINT]
    agv fleet list | status [--connect ENDPOINT]
    agv fleet station [NODE --broken [--reason TEXT] | NODE --repaired] [--connect ENDPOINT]
    agv eval dispatch [--instances N] [--tasks N] [--jobs N]
    agv eval nav [--episodes N] [--layouts A,B,C,D] [--methods hybrid,follower] [--seed S] [--write]
    agv eval nav --latency-only [--write]
    agv train dispatch [--episodes N] [--seed S] [--out models/id3qn_dispatch.pt]
    agv train nav [--config FILE] [--variant holonomic|differential|residual] [--steps N] [--seed S]
    agv plant serve --scenario FILE --can agv_tcp:127.0.0.1:PORT [--fleet ENDPOINT] [--duration-s S] [--summary F]
    agv onboard run --can INTERFACE:CHANNEL --zenoh ENDPOINT --agv-id ID [--duration-s S] [--summary FILE]
    agv zenoh router --listen tcp/127.0.0.1:PORT [--connect ENDPOINT]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from interfaces.config_loading import ConfigError
from interfaces.zenoh_transport import check_endpoint

DEFAULT_FLEET_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_SPIN_US = 200  # hil.realtime.DEFAULT_SPIN_US (not imported here: `agv --help` stays instant)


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
    run.add_argument("--mcap", type=Path, metavar="FILE", help="also record the run as an MCAP log (hil/mcap_log.py)")

    profile = commands.add_parser("profile", help="timing and latency profile of a run, or `compare A B`")
    profile.add_argument("run", help="an MCAP log, a run folder or a summary JSON; or `compare`")
    profile.add_argument("others", nargs="*", help="with `compare`: the runs A and B (or profile JSONs); otherwise "
                         "more MCAP logs of the same run (a real-time run's plant, onboard and observer files)")
    profile.add_argument("--json", type=Path, metavar="FILE", help="write the profile as JSON")
    profile.add_argument("--plots", type=Path, metavar="DIR", help="write PNG plots (profile_*.png) here")
    profile.add_argument("--plot-prefix", default="profile_", help="file name prefix of the plots (default profile_)")
    profile.add_argument("--max-regression", default="10%", help="compare: allowed growth of a tracked metric")
    profile.add_argument("--min-delta-us", type=float, default=0.0,
                         help="compare: a growth below this many microseconds never counts (noise floor)")
    profile.add_argument("--from-s", type=float, default=0.0,
                         help="leave out rate-group runs before this run time (start-up; MCAP logs only)")

    log = commands.add_parser("log", help="MCAP run logs").add_subparsers(dest="log_command", required=True)
    export = log.add_parser("export", help="one CSV per channel of an MCAP log")
    export.add_argument("file", type=Path)
    export.add_argument("--out", type=Path, required=True, help="folder for the CSV files")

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
    submit.add_argument("--hazardous", action="store_true",
                        help="a hazardous load: its vehicle keeps the fleet's separation from every other")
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
    _add_realtime_parsers(commands)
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
    enav = evaluate.add_parser("nav", help="seed 002's Table 3: SAC, DWA, route follower, hybrid on layouts A-D")
    enav.add_argument("--episodes", type=int, default=100, help="episodes per layout and method (default 100)")
    enav.add_argument("--layouts", default="A,B,C,D", help="comma-separated layouts (default A,B,C,D)")
    enav.add_argument("--write", action="store_true",
                      help="write the table (or with --latency-only the latency) into BENCHMARKS.md")
    enav.add_argument("--methods", help="comma-separated rows to run: sac-holonomic, sac-differential, dwa, follower, "
                      "hybrid (default all; --write needs all)")
    enav.add_argument("--seed", type=int, help="episode seed (default the table's, learning.train_nav.EVAL_SEED; "
                      "--write needs the default)")
    enav.add_argument("--latency-only", action="store_true",
                      help="measure only the policy's inference latency (10,000 calls, one thread); with --write "
                      "into its own section (nav-latency), which the table's section points to")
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
    tnav = training.add_parser("nav", help="train the SAC local navigation policy (issue 5) on the fast environment")
    tnav.add_argument("--config", type=Path, help="YAML overriding learning.train_nav.TrainConfig")
    tnav.add_argument("--variant", choices=("holonomic", "differential", "residual"),
                      help="action variant (default holonomic; residual: SAC on top of the route follower)")
    tnav.add_argument("--steps", type=int, help="environment transitions (default: the config's)")
    tnav.add_argument("--seed", type=int, help="seed (default 0)")
    tnav.add_argument("--out", type=Path, help="weights (default models/nav_sac_<variant>.pt; card beside it)")
    tnav.add_argument("--figure", type=Path, help="learning curve (default docs/figures/nav_sac_<variant>_curve.png)")
    tnav.add_argument("--checkpoints", type=Path, default=Path("runs/nav_sac"), help="checkpoint folder")
    tnav.add_argument("--no-benchmarks-md", action="store_true", help="do not write the table to BENCHMARKS.md")
    return parser


def _add_realtime_parsers(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """`plant serve`, `onboard run`, `zenoh router`: the real-time bench's processes (docs/realtime.md)."""
    plant = commands.add_parser("plant", help="the plant and device firmware on the wall clock").add_subparsers(
        dest="plant_command", required=True)
    pserve = plant.add_parser("serve", help="plant + every AGV's firmware of a scenario, in real time")
    pserve.add_argument("--scenario", type=Path, help="scenario YAML (default: hil/scenarios/default.yaml)")
    pserve.add_argument("--can", required=True, metavar="INTERFACE:CHANNEL",
                        help="agv_tcp:127.0.0.1:PORT (this process hosts the hub; AGV agv1 is bus agv1) or e.g. "
                        "socketcan:vcan0 (one AGV) / socketcan:vcan_{serial}")
    pserve.add_argument("--join-hub", action="store_true", help="agv_tcp: connect to a running hub, host none")
    pserve.add_argument("--fleet", type=_endpoint, metavar="ENDPOINT",
                        help="submit the scenario's tasks at their release times to the fleet manager here")
    onboard = commands.add_parser("onboard", help="the vehicle computer").add_subparsers(
        dest="onboard_command", required=True)
    orun = onboard.add_parser("run", help="one OnboardComputer on the wall clock (also the HIL entry point)")
    orun.add_argument("--can", required=True, metavar="INTERFACE:CHANNEL",
                      help="any python-can interface: agv_tcp:127.0.0.1:PORT, socketcan:can0, pcan:PCAN_USBBUS1, ...")
    orun.add_argument("--zenoh", type=_endpoint, action="append", required=True, metavar="ENDPOINT",
                      help="connect here: the fleet manager's or a router's endpoint (repeatable)")
    orun.add_argument("--zenoh-listen", type=_endpoint, action="append", default=[], metavar="ENDPOINT",
                      help="also listen here, so an observer can reach this vehicle's session directly")
    orun.add_argument("--agv-id", required=True, help="the vehicle's serial number in the scenario")
    orun.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer",
                      help="client when --zenoh is a router's endpoint (a router does not forward peer to peer)")
    orun.add_argument("--phase-us", type=int, default=5000, help="release grid offset from the host's whole "
                      "seconds of CLOCK_MONOTONIC, where the plant's is 0 (default 5000: IMU samples arrive first)")
    orun.add_argument("--scenario", type=Path, help="commissioning data: layout, vehicle, start node "
                      "(default: hil/scenarios/default.yaml)")
    orun.add_argument("--nav-decision", choices=("process", "inline"), default="process",
                      help="where the navigation policy decides (scenario `navigation: {mode: policy}`): a process of "
                      "its own one real-time priority below this one (default), or inline in the navigation group")
    orun.add_argument("--nav-warm-up-ms", type=float, default=2.0, metavar="MS",
                      help="decision process: a forward pass this long before each request is due, so that the "
                      "decision finds warm caches (default 2; 0: off)")
    for p in (pserve, orun):
        p.add_argument("--duration-s", type=float, help="stop after this long (default: until SIGINT/SIGTERM)")
        p.add_argument("--summary", type=Path, help="write the run summary (JSON) here at the end")
        p.add_argument("--mcap", type=Path, metavar="FILE", help="record this process's view of the run as an MCAP "
                       "log (hil/mcap_log.py; `agv profile` merges a run's files)")
        p.add_argument("--spin-us", type=int, default=DEFAULT_SPIN_US,
                       help=f"spin this long before each release (default {DEFAULT_SPIN_US}; bench/realtime_bench.py)")
        p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                       help="run under SCHED_FIFO at priority N (1-99, needs CAP_SYS_NICE; default: normal)")
        p.add_argument("--cpu-wakeup-latency-us", type=int, metavar="US",
                       help="hold the kernel's PM QoS request (/dev/cpu_dma_latency) at US while running: no CPU "
                       "idles in a state slower to leave (0: poll; as cyclictest; default: leave them)")
    zenoh_cmd = commands.add_parser("zenoh", help="Zenoh infrastructure").add_subparsers(
        dest="zenoh_command", required=True)
    router = zenoh_cmd.add_parser("router", help="a router-mode Zenoh session (no zenohd needed)")
    router.add_argument("--listen", type=_endpoint, action="append", required=True, metavar="ENDPOINT")
    router.add_argument("--connect", type=_endpoint, action="append", default=[], metavar="ENDPOINT",
                        help="another router (a site's routers joined)")


def _realtime(args: argparse.Namespace) -> int:
    import threading

    from fleet_manager.daemon import stop_on_signals
    from hil.realtime import hold_cpu_wakeup_latency, run_router, set_realtime_priority
    from hil.scenario import DEFAULT_SCENARIO, load_scenario

    if args.command == "zenoh":
        run_router(args.listen, args.connect, on_ready=lambda: print(f"agv zenoh router: up on {args.listen}",
                                                                       flush=True))
        return 0
    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO)
    stop = threading.Event()
    priority = set_realtime_priority(args.rt_priority)
    cpu_wakeup_latency = hold_cpu_wakeup_latency(args.cpu_wakeup_latency_us)
    server: Any
    if args.command == "plant":
        from hil.realtime_plant import PlantServer

        server = PlantServer(scenario, args.can, host_hub=not args.join_hub, fleet_endpoint=args.fleet,
                             spin_us=args.spin_us, rt_priority=args.rt_priority, mcap=args.mcap)
        where = f"hub {server.hub.address}" if server.hub is not None else args.can
        print(f"agv plant serve: scenario '{scenario.name}', {len(server.vehicles)} AGV(s), CAN {where}", flush=True)
    else:
        from hil.realtime_onboard import OnboardProcess

        server = OnboardProcess(scenario, args.agv_id, args.can, args.zenoh, args.zenoh_listen, spin_us=args.spin_us,
                                phase_us=args.phase_us, zenoh_mode=args.zenoh_mode, mcap=args.mcap,
                                nav_decision=args.nav_decision, nav_warm_up_ms=args.nav_warm_up_ms)
        print(f"agv onboard run: {args.agv_id} on {server.can_spec}, Zenoh {args.zenoh}", flush=True)
    server.priority = priority
    server.cpu_wakeup_latency = cpu_wakeup_latency
    try:
        with stop_on_signals(stop):
            server.run(args.duration_s, stop)
    finally:
        summary = server.write_summary(args.summary) if args.summary else server.summary()
        server.close()
    print(f"stopped ({summary['ended_by']}) after {summary['wall_time_s']:.1f} s"
          + (f"; summary {args.summary}" if args.summary else ""), flush=True)
    return 0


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


def _train_nav(args: argparse.Namespace) -> int:
    from learning import train_nav

    cfg = train_nav.load_train_config(args.config, variant=args.variant, steps=args.steps, seed=args.seed)
    out = args.out or Path(f"models/nav_sac_{cfg.variant}.pt")
    figure = args.figure or Path(f"docs/figures/nav_sac_{cfg.variant}_curve.png")
    command = f"agv train nav --variant {cfg.variant} --steps {cfg.steps} --seed {cfg.seed}"
    command += f" --config {args.config}" if args.config else ""
    result, rows, card = train_nav.run(cfg, out, figure, command, args.checkpoints / f"{cfg.variant}_seed{cfg.seed}")
    print(train_nav.format_table(rows))
    if not args.no_benchmarks_md:
        from tools.benchmarks_md import write_section

        capped = " (stopped by the wall cap)" if result.steps < cfg.steps else ""
        policy = ("the hybrid as onboard (route follower + this residual's mean + the predictive guard + the stop "
                  "layer; the guard was in the training loop too)" if cfg.variant == "residual"
                  else "deterministic policy (the mean action)")
        body = (f"Command: `.venv/bin/{command}` ({result.steps} steps{capped}, {result.updates} updates, wall "
                f"{result.wall_s:.0f} s); {policy}, 100 episodes per layout at 5 pedestrians and 3 peer "
                f"AGVs, from `{card}`:\n\n{train_nav.format_table(rows)}\n")
        print(f"updated {write_section(f'nav-sac-{cfg.variant}', f'SAC navigation, {cfg.variant} (fast env)', body)}")
    print(f"wrote {out}, {card}, {figure}; {result.steps} steps, {result.updates} updates, wall {result.wall_s:.0f} s")
    return 0


def _eval_nav(args: argparse.Namespace) -> int:
    import os
    import time

    import torch

    from learning import eval_nav
    from learning.train_nav import EVAL_SEED
    from tools.benchmarks_md import write_section

    torch.set_num_threads(1)  # the shared machine; the latency is measured on one thread anyway
    if args.latency_only:  # on its own, so that it can be run on a quiet machine
        command = "agv eval nav --latency-only" + (" --write" if args.write else "")
        body = eval_nav.format_latency_section(eval_nav.policy_latency(), command, os.getloadavg())
        print(body)
        if args.write:
            print(f"updated {write_section(*eval_nav.LATENCY_SECTION, body)}")
        return 0
    methods = eval_nav.default_methods()
    if args.methods:
        try:
            methods = eval_nav.select_methods(methods, args.methods.split(","))
        except ValueError as e:
            print(f"agv eval nav: {e}", file=sys.stderr)
            return 2
    seed = EVAL_SEED if args.seed is None else args.seed
    if args.write and (len(methods) < len(eval_nav.METHOD_ORDER) or seed != EVAL_SEED):
        print("agv eval nav: --write writes Table 3 whole: all methods, the default seed", file=sys.stderr)
        return 2
    layouts = [x.strip().upper() for x in args.layouts.split(",") if x.strip()]
    command = f"agv eval nav --episodes {args.episodes} --layouts {','.join(layouts)}"
    command += f" --methods {args.methods}" if args.methods else ""
    command += f" --seed {seed}" if args.seed is not None else ""
    command += " --write" if args.write else ""
    t0 = time.perf_counter()
    rows = eval_nav.run_table(methods, layouts, args.episodes, seed)
    wall_s = time.perf_counter() - t0
    body = eval_nav.format_section(rows, methods, None, command, wall_s, seed)
    print(body)
    if args.write:
        print(f"updated {write_section(*eval_nav.TABLE_SECTION, body)}")
    return 0


def _eval_dispatch(args: argparse.Namespace) -> int:
    import time

    from fleet_manager.dispatch.evaluate import format_tables, format_verdict, run_table, summarize, verdict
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
    judged = verdict(results)
    if judged is not None:
        tables += "\n\n" + format_verdict(judged)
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
            f"the shipped weights `{args.id3qn}` (card: `{args.id3qn.with_suffix('.md')}`; decisions 43, 51), greedy,",
            "no training here. The paper's figures come from its Unity twin (A* paths, collision",
            "avoidance, PID motion): compare the ordering of the strategies, not the values.",
            "", tables])
        print(f"updated {write_section('dispatch-eval', 'Dispatch strategies (seed 000, Tables 6-7)', body)}")
    card_body = f"Command: `.venv/bin/{command}` (wall time {wall_s:.1f} s), from BENCHMARKS.md:\n\n{tables}"
    if args.instances == 10 and args.tasks == 500 and update_card_evaluation(args.id3qn.with_suffix(".md"), card_body):
        print(f"updated {args.id3qn.with_suffix('.md')}")
    return 0


def _sil_run(args: argparse.Namespace) -> int:
    from hil.mcap_log import McapRecorder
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
    recorder = None
    if args.mcap is not None:
        recorder = McapRecorder.for_scenario(args.mcap, scenario, args.seed)
    bench = SilBench(scenario, seed=args.seed, db_path=out / "fleet.sqlite", zenoh_listen=tuple(args.zenoh_listen),
                     recorder=recorder)
    if args.zenoh_listen:
        print(f"  Zenoh traffic of this run is reachable at {', '.join(args.zenoh_listen)}")
    try:
        def progress(t_s: float, done: int, total: int) -> None:
            if not args.quiet:
                print(f"  t = {t_s:6.1f} s sim   tasks {done}/{total}", flush=True)
        bench.run(progress)
        summary = bench.summary()
        written = write_run_folder(bench, summary, out)
        if recorder is not None:
            written.append(recorder.close(summary))
    finally:
        bench.close()
        if recorder is not None:
            recorder.close()  # a run that failed: what was recorded, without a summary
    print(summary_table(summary))
    print(f"run folder: {out}  ({', '.join(p.name for p in written)})")
    ok = summary["tasks_done"] == summary["tasks_total"] and summary["collisions"] == 0
    return 0 if ok else 1


def _profile(args: argparse.Namespace) -> int:
    from tools.profile import main_compare, main_profile

    if args.run == "compare":
        if len(args.others) != 2:
            print("agv profile compare: give two runs, A (the baseline) and B", file=sys.stderr)
            return 2
        try:
            return main_compare(Path(args.others[0]), Path(args.others[1]), args.max_regression, args.min_delta_us,
                                args.from_s)
        except ValueError as exc:
            print(f"agv profile compare: {exc}", file=sys.stderr)
            return 2
    runs = [Path(args.run), *map(Path, args.others)]
    if len(runs) > 1 and any(r.suffix != ".mcap" for r in runs):
        print("agv profile: one RUN, or several MCAP logs of one run (or `compare A B`)", file=sys.stderr)
        return 2
    return main_profile(runs, args.json, args.plots, args.from_s, args.plot_prefix)


def _log_export(args: argparse.Namespace) -> int:
    from tools.log_export import export_csv

    written = export_csv(args.file, args.out)
    print(f"agv log export: {len(written)} CSV files in {args.out}")
    return 0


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
        reply = daemon.submit_task_remote(args.connect, args.from_node, args.to_node, timeout_s=args.timeout,
                                          hazardous=args.hazardous)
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
        if args.command == "profile":
            return _profile(args)
        if args.command == "log":
            return _log_export(args)
        if args.command == "eval":
            return _eval_nav(args) if args.eval_command == "nav" else _eval_dispatch(args)
        if args.command == "train":
            return _train_nav(args) if args.train_command == "nav" else _train_dispatch(args)
        if args.command in ("plant", "onboard", "zenoh"):
            return _realtime(args)
        return _fleet(args)
    except ConfigError as exc:
        print(f"agv: {exc}", file=sys.stderr)
        return 2
    except TimeoutError as exc:
        print(f"agv: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
