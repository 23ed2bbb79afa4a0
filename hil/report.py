"""The run folder of a SIL run: summary.json, the scenario it ran, the run log (events.jsonl),
trajectories and the path plot, and the summary table printed for a person."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: benches run headless
import matplotlib.pyplot as plt
from matplotlib.patches import Rectangle

from hil.layout_map import draw_friction_zones, draw_obstacles
from hil.sil_bench import SilBench


def write_run_folder(bench: SilBench, summary: dict[str, Any], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    summary_path = out_dir / "summary.json"
    summary_path.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    written.append(summary_path)
    scenario_path = out_dir / "scenario.yaml"
    scenario_path.write_text(bench.scenario.text, encoding="utf-8")
    written.append(scenario_path)
    written.append(_write_trajectories(bench, out_dir / "trajectories.csv"))
    written.append(bench.log.write_jsonl(out_dir / "events.jsonl"))
    written.append(plot_paths(bench, out_dir / "paths.png"))
    return written


def _write_trajectories(bench: SilBench, path: Path) -> Path:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "agv", "truth_x_m", "truth_y_m", "truth_yaw_rad", "est_x_m", "est_y_m", "est_yaw_rad"])
        for rig in bench.agvs:
            for truth, est in zip(rig.truth, rig.estimate, strict=True):
                w.writerow([f"{truth[0]:.1f}", rig.serial, *(f"{v:.4f}" for v in truth[1:]),
                            *(f"{v:.4f}" for v in est[1:])])
    return path


def plot_paths(bench: SilBench, path: Path) -> Path:
    layout = bench.scenario.layout
    w, h = layout.floor_size_m
    fig, ax = plt.subplots(figsize=(max(6.0, w * 0.65), max(4.5, h * 0.65)), dpi=110)
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, lw=2.0, ec="0.2"))
    draw_obstacles(ax, layout)
    draw_friction_zones(ax, bench.plant.friction_zones)  # the layout's and those a fault laid
    for edge in layout.edges:
        a, b = layout.nodes[edge.node_a], layout.nodes[edge.node_b]
        ax.plot([a.x_m, b.x_m], [a.y_m, b.y_m], color="0.85", lw=4, solid_capstyle="round", zorder=1)
    for node in layout.nodes.values():
        ax.plot(node.x_m, node.y_m, "o", color="0.6", ms=3, zorder=2)
        ax.annotate(node.node_id, (node.x_m, node.y_m), textcoords="offset points", xytext=(3, 3), fontsize=6,
                    color="0.45")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, rig in enumerate(bench.agvs):
        color = colors[i % len(colors)]
        for j, route in enumerate(rig.computer.accepted_routes):
            xs, ys = zip(*route, strict=True) if route else ((), ())
            ax.plot(xs, ys, "--", color=color, lw=1.0, alpha=0.6, label=f"{rig.serial} planned" if j == 0 else None)
        if rig.truth:
            _, tx, ty, _ = zip(*rig.truth, strict=True)
            _, ex, ey, _ = zip(*rig.estimate, strict=True)
            ax.plot(tx, ty, "-", color=color, lw=1.6, label=f"{rig.serial} ground truth")
            ax.plot(ex, ey, ":", color="black", lw=0.9, alpha=0.8, label="estimate" if i == 0 else None)
            ax.plot(tx[0], ty[0], "s", color=color, ms=6)
    if bench.crowd_track:
        tracks = list(zip(*(positions for _, positions in bench.crowd_track), strict=True))
        for j, track in enumerate(tracks):
            xs, ys = zip(*track, strict=True)
            ax.plot(xs, ys, "-", color="0.55", lw=0.6, alpha=0.7, zorder=1.8, label="pedestrians" if j == 0 else None)
    for i, event in enumerate(bench.plant.collisions):
        body = bench.plant.agvs[event.agv]
        ax.plot(*_position_at(bench, event.agv, event.time_s, (body.x_m, body.y_m)), "x", color="red", ms=9, mew=2,
                zorder=8, label="contact" if i == 0 else None)
    ax.set_xlim(-0.5, w + 0.5)
    ax.set_ylim(-0.5, h + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{bench.scenario.name}: planned route, ground truth and estimate (seed {bench.seed})")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _position_at(bench: SilBench, serial: str, t_s: float, fallback: tuple[float, float]) -> tuple[float, float]:
    """Where an AGV was at t_s, from its 10 Hz ground-truth samples."""
    truth = bench.rig(serial).truth
    before = [s for s in truth if s[0] <= t_s]
    return (before[-1][1], before[-1][2]) if before else fallback


def deterministic_part(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary without the fields measured on the wall clock (the summary names them itself):
    what must be identical for the same scenario and seed."""
    out: dict[str, Any] = json.loads(json.dumps(summary))
    for field in out["wall_clock_fields"]:
        if field.startswith("agvs.*."):
            for agv in out["agvs"].values():
                agv.pop(field.removeprefix("agvs.*."), None)
        else:
            out.pop(field, None)
    return out


def summary_table(summary: dict[str, Any]) -> str:
    rows = [
        ("tasks done / total", f"{summary['tasks_done']} / {summary['tasks_total']}"),
        ("mean task time", _fmt(summary["mean_task_time_s"], "s")),
        ("distance driven", _fmt(summary["distance_driven_m"], "m")),
        ("collisions", str(summary["collisions"])),
        ("position error RMSE / max", f"{summary['position_rmse_m'] * 100:.2f} cm / "
                                      f"{summary['position_max_error_m'] * 100:.2f} cm"),
        ("yaw error RMSE", _fmt(summary["yaw_rmse_deg"], "deg")),
        ("deadline overruns", str(summary["deadline_overruns"])),
        ("CAN frames per sim s per AGV", _fmt(summary["can_frames_per_sim_s_per_agv"], "")),
        *_can_rows(summary),
        ("simulated / wall time", f"{summary['sim_time_s']:.1f} s / {summary['wall_time_s']:.1f} s"),
        ("real-time factor", _fmt(summary["real_time_factor"], "x")),
        ("ended by", summary["ended_by"]),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"  {k.ljust(width)}  {v}" for k, v in rows]
    for fault in summary.get("faults", []):
        lines.append(f"  fault {fault['label']}: {fault['detail']}")
        first = [f"onboard +{fault['first_onboard_reaction_s']:.3f} s" if fault["first_onboard_reaction_s"] is not None
                 else "onboard: no reaction",
                 f"fleet +{fault['first_fleet_reaction_s']:.3f} s" if fault["first_fleet_reaction_s"] is not None
                 else "fleet: no reaction"]
        lines.append(f"    first reactions: {', '.join(first)}")
        lines.extend(f"    {r}" for r in fault["reactions"][:4])
    return "\n".join([f"SIL run '{summary['scenario']}', seed {summary['seed']}", *lines])


def _can_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    buses = [a["can_bus"] for a in summary["agvs"].values() if a.get("can_bus", {}).get("bitrate_bit_s")]
    if not buses:
        return []
    worst = max(((bus["per_id"][i]["p99_us"], i) for bus in buses for i in bus["per_id"]), default=(0.0, "-"))
    return [
        ("CAN bus load, run / peak 100 ms", f"{max(b['load_percent'] for b in buses):.1f} % / "
                                      f"{max(b['peak_load_percent'] for b in buses):.1f} % at "
                                      f"{buses[0]['bitrate_bit_s'] // 1000} kbit/s"),
        ("CAN latency p99, worst id", f"{worst[0] / 1000:.2f} ms ({worst[1]})"),
        ("CAN frames lost / error frames",
         f"{sum(b['lost'] for b in buses)} / {sum(b['error_frames'] for b in buses)}"),
    ]


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    return f"{value:.2f} {unit}".strip()
