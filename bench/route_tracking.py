"""Route tracking at 1.0 m/s in warehouse A (issue 4): cross-track error of the ground-truth chassis against
the ordered path, and the pose at every node arrival against the order's allowed deviation.

    .venv/bin/python bench/route_tracking.py [--scenario FILE] [--write]

Runs hil/scenarios/tracking_a.yaml (one MX-1, five transport tasks over the long lanes) in the lockstep
SIL bench. Every navigation period (20 Hz), right after the vehicle's navigation group has run, it samples
the plant's chassis pose (ground truth) and the EKF estimate the vehicle drives on, and measures both
against the polyline of the accepted order's nodes (`computer.accepted_routes`):

- total error: ground truth vs path (what the floor sees);
- controller error: EKF estimate vs path (what the follower controls; the rest is localization error).

Samples are taken while the vehicle moves (ground-truth speed >= 0.05 m/s); they are split into straights
and corners (within 0.5 m of a node where the path turns), and cruise (>= 0.9 m/s). A node arrival is the
navigation step in which the executor marks a node traversed: the ground-truth distance to the node and
heading error are compared with the node's allowedDeviationXY / allowedDeviationTheta. The first node of each
order is left out: it is traversed on acceptance, where the previous order's last node left the vehicle.
--write replaces the route-tracking section of BENCHMARKS.md and writes docs/figures/route_tracking.png.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: benches run headless
import matplotlib.pyplot as plt
import numpy as np

from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import AgvRig, SilBench
from interfaces.rates import RATES
from interfaces.vda5050 import Node
from onboard.order_executor import DEFAULT_DEVIATION_THETA_RAD, DEFAULT_DEVIATION_XY_M
from tools.benchmarks_md import write_section

FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "route_tracking.png"
MOVING_M_S = 0.05
CRUISE_M_S = 0.9
CORNER_RADIUS_M = 0.5
CORNER_TURN_RAD = math.radians(5.0)  # a node where the path turns by more than this is a corner
GOAL_P95_M = 0.05


def _segment_distance_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.hypot(*(p - a - t * ab)))


def _turn_rad(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    u, v = b - a, c - b
    cos_turn = float(u @ v) / max(float(np.hypot(*u) * np.hypot(*v)), 1e-12)
    return math.acos(min(max(cos_turn, -1.0), 1.0))


@dataclass
class Arrival:
    t_s: float
    node_id: str
    stop: bool  # a node with a heading to hold: an action or the order's end
    xy_error_m: float  # ground truth to the node
    theta_error_rad: float | None
    allowed_xy_m: float
    allowed_theta_rad: float | None
    estimate_xy_error_m: float  # the EKF's pose, which the executor judged

    @property
    def outside(self) -> bool:
        if self.xy_error_m > self.allowed_xy_m:
            return True
        return self.theta_error_rad is not None and self.allowed_theta_rad is not None \
            and self.theta_error_rad > self.allowed_theta_rad


@dataclass
class TrackingProbe:
    """Attached to a SilBench: samples truth and estimate against the ordered path every navigation period,
    and records each node arrival (bench tasks scheduled around the vehicle's navigation group)."""

    rig: AgvRig
    t_s: list[float] = field(default_factory=list)
    truth: list[tuple[float, float]] = field(default_factory=list)
    estimate: list[tuple[float, float]] = field(default_factory=list)
    speed_m_s: list[float] = field(default_factory=list)
    total_m: list[float] = field(default_factory=list)  # ground truth to the ordered path
    controller_m: list[float] = field(default_factory=list)  # EKF estimate to the ordered path
    corner: list[bool] = field(default_factory=list)
    arrivals: list[Arrival] = field(default_factory=list)
    routes: list[np.ndarray] = field(default_factory=list)
    _held: list[Node] = field(default_factory=list)
    _route: list[tuple[float, float]] | None = None  # the computer's route that routes[-1] was made from

    def attach(self, bench: SilBench) -> None:
        # Estimation runs before navigation at every navigation instant (interfaces/rates.py table order),
        # and nothing else runs between: what the executor holds here is what navigation starts from.
        bench.scheduler.add("estimation", "bench.tracking", self._before_navigation)
        bench.scheduler.add("navigation", "bench.tracking", self._after_navigation)

    def _before_navigation(self, now_us: int) -> None:
        if now_us % RATES["navigation"].period_us == 0:
            self._held = list(self.rig.computer.executor.nodes)

    def _after_navigation(self, now_us: int) -> None:
        computer, body = self.rig.computer, self.rig.firmware.body
        t = now_us / 1e6
        still = {id(n) for n in computer.executor.nodes}
        for node in self._held:
            if id(node) not in still:
                self._arrival(t, node)
        if not computer.accepted_routes:
            return
        latest = computer.accepted_routes[-1]
        if latest is not self._route:  # a new order, or an update stitched onto the last route (a new list)
            if len(computer.accepted_routes) > len(self.routes):
                self.routes.append(np.asarray(latest, dtype=np.float64))
            else:
                self.routes[-1] = np.asarray(latest, dtype=np.float64)
            self._route = latest
        route = self.routes[-1]
        speed = math.hypot(*body.velocity_world)
        if len(route) < 2 or not computer.follower.active or speed < MOVING_M_S:
            return
        # The ordered path near the vehicle: the lane from the last node traversed, and its neighbours
        # (a corner is rounded across two lanes; a pick point turns the route back onto the same lane).
        last = len(route) - len(computer.executor.nodes) - 1
        window = range(max(last - 1, 0), min(last + 2, len(route) - 1))
        truth = np.array([body.x_m, body.y_m])
        ekf = np.array([computer.ekf.x_m, computer.ekf.y_m])
        self.t_s.append(t)
        self.truth.append((body.x_m, body.y_m))
        self.estimate.append((computer.ekf.x_m, computer.ekf.y_m))
        self.speed_m_s.append(speed)
        self.total_m.append(min(_segment_distance_m(truth, route[j], route[j + 1]) for j in window))
        self.controller_m.append(min(_segment_distance_m(ekf, route[j], route[j + 1]) for j in window))
        corners = [route[k] for k in range(1, len(route) - 1)
                   if _turn_rad(route[k - 1], route[k], route[k + 1]) > CORNER_TURN_RAD]
        self.corner.append(any(math.dist(truth, c) <= CORNER_RADIUS_M for c in corners))

    def _arrival(self, t_s: float, node: Node) -> None:
        p = node.node_position
        if p is None:
            return
        body, ekf = self.rig.firmware.body, self.rig.computer.ekf
        allowed_xy = p.allowed_deviation_xy or DEFAULT_DEVIATION_XY_M  # 0: the vehicle's default (order.schema)
        theta_error = allowed_theta = None
        if p.theta is not None:
            theta_error = abs(math.remainder(body.yaw_rad - p.theta, math.tau))
            allowed_theta = (p.allowed_deviation_theta if p.allowed_deviation_theta is not None
                             else DEFAULT_DEVIATION_THETA_RAD)
        self.arrivals.append(Arrival(
            t_s, node.node_id, p.theta is not None, math.hypot(body.x_m - p.x, body.y_m - p.y), theta_error,
            allowed_xy, allowed_theta, math.hypot(ekf.x_m - p.x, ekf.y_m - p.y)))


def run_tracking(scenario_path: Path, until_s: float | None = None) -> tuple[TrackingProbe, dict[str, object]]:
    scenario = load_scenario(scenario_path)
    with tempfile.TemporaryDirectory(prefix="agv-tracking-") as tmp:
        bench = SilBench(scenario, db_path=Path(tmp) / "fleet.sqlite")
        try:
            probe = TrackingProbe(bench.rig(scenario.agvs[0].serial_number))
            probe.attach(bench)
            bench.run(lambda t, done, total: print(f"  t = {t:6.1f} s sim, tasks {done}/{total}", flush=True),
                      progress_every_s=30.0, until_s=until_s)
            summary = bench.summary()
            summary["nav"] = dict(vars(probe.rig.computer.nav))
        finally:
            bench.close()
    return probe, summary


def _stats_cm(values: np.ndarray) -> str:
    if values.size == 0:
        return "| - | - | - | 0 |"
    p50, p95 = np.percentile(values, [50, 95]) * 100
    return f"| {p50:.1f} | {p95:.1f} | {values.max() * 100:.1f} | {values.size} |"


def tracking_table(probe: TrackingProbe) -> list[str]:
    total, controller = np.array(probe.total_m), np.array(probe.controller_m)
    corner, speed = np.array(probe.corner, dtype=bool), np.array(probe.speed_m_s)
    subsets = [("all, moving", np.ones_like(corner)), ("straights", ~corner),
               (f"corners (within {CORNER_RADIUS_M} m of a turning node)", corner),
               (f"cruise (>= {CRUISE_M_S} m/s)", speed >= CRUISE_M_S)]
    lines = ["| samples | total p50 (cm) | total p95 | total max | n | controller p50 (cm) | controller p95 | "
             "controller max | n |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, mask in subsets:
        lines.append(f"| {name} {_stats_cm(total[mask])}{_stats_cm(controller[mask])[1:]}")
    return lines


def arrival_table(probe: TrackingProbe) -> list[str]:
    lines = ["| nodes | count | max xy error (cm) | allowed xy (cm) | max heading error (deg) | allowed (deg) | "
             "outside (truth) | max EKF xy error (cm) |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, stop in (("stops (actions, order end)", True), ("pass-through", False)):
        group = [a for a in probe.arrivals if a.stop is stop]
        if not group:
            continue
        allowed_xy = sorted({a.allowed_xy_m for a in group})
        thetas = [a.theta_error_rad for a in group if a.theta_error_rad is not None]
        allowed_theta = sorted({a.allowed_theta_rad for a in group if a.allowed_theta_rad is not None})
        lines.append(
            f"| {name} | {len(group)} | {max(a.xy_error_m for a in group) * 100:.1f} | "
            f"{'/'.join(f'{v * 100:g}' for v in allowed_xy)} | "
            f"{f'{math.degrees(max(thetas)):.2f}' if thetas else '-'} | "
            f"{'/'.join(f'{math.degrees(v):.1f}' for v in allowed_theta) or '-'} | "
            f"{sum(a.outside for a in group)} | {max(a.estimate_xy_error_m for a in group) * 100:.1f} |")
    return lines


def plot(probe: TrackingProbe, path: Path) -> None:
    t, total, controller = np.array(probe.t_s), np.array(probe.total_m), np.array(probe.controller_m)
    truth = np.array(probe.truth)
    fig = plt.figure(figsize=(13, 9), dpi=110)
    grid = fig.add_gridspec(2, 2, height_ratios=[1.6, 1.0])
    ax = fig.add_subplot(grid[0, 0])
    for k, route in enumerate(probe.routes):
        ax.plot(route[:, 0], route[:, 1], "-o", color="0.55", lw=2.5, ms=3, label="ordered path" if k == 0 else None)
    ax.plot(truth[:, 0], truth[:, 1], ".", color="C3", ms=1.5, label="ground truth (moving)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("warehouse A: ordered paths and the chassis")
    ax.legend(loc="upper right", fontsize=8)
    # A close-up of the sharpest corner error, where the centimetres are visible.
    zoom = fig.add_subplot(grid[0, 1])
    centre = truth[int(np.argmax(np.where(probe.corner, total, -1.0)))] if any(probe.corner) else truth[0]
    for route in probe.routes:
        zoom.plot(route[:, 0], route[:, 1], "-o", color="0.55", lw=2.5, ms=4)
    near = np.hypot(truth[:, 0] - centre[0], truth[:, 1] - centre[1]) < 1.0
    zoom.plot(truth[near, 0], truth[near, 1], ".", color="C3", ms=3, label="ground truth")
    est = np.array(probe.estimate)
    zoom.plot(est[near, 0], est[near, 1], ".", color="C0", ms=2, label="EKF estimate")
    zoom.set_xlim(centre[0] - 0.8, centre[0] + 0.8)
    zoom.set_ylim(centre[1] - 0.8, centre[1] + 0.8)
    zoom.set_aspect("equal")
    zoom.set_title("close-up: the corner with the largest error")
    zoom.legend(loc="upper right", fontsize=8)
    ax2 = fig.add_subplot(grid[1, :])
    ax2.plot(t, total * 100, ".", ms=2, color="C3", label="total: ground truth vs path")
    ax2.plot(t, controller * 100, ".", ms=1.5, color="C0", alpha=0.6, label="controller: EKF vs path")
    ax2.axhline(GOAL_P95_M * 100, color="k", ls="--", lw=1, label="5 cm (goal for p95)")
    ax2.set_xlabel("simulated time (s)")
    ax2.set_ylabel("cross-track error (cm)")
    ax2.set_title("cross-track error while moving, every navigation period")
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=SCENARIOS_DIR / "tracking_a.yaml")
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--figure", type=Path, help=f"write the figure here (--write: {FIGURE.name} in docs/figures)")
    args = parser.parse_args()
    probe, summary = run_tracking(args.scenario)
    nav = summary["nav"]
    assert isinstance(nav, dict)
    speed = np.array(probe.speed_m_s)
    outside = sum(a.outside for a in probe.arrivals)
    lines = [
        f"Command: `.venv/bin/python bench/route_tracking.py --write` ({platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores). Scenario `{args.scenario.stem}`: {summary['sim_time_s']:.0f} s simulated, "
        f"tasks {summary['tasks_done']}/{summary['tasks_total']}, ended by {summary['ended_by']}; edges' maxSpeed "
        f"1.0 m/s, top ground-truth speed {speed.max():.2f} m/s, {np.mean(speed >= CRUISE_M_S) * 100:.0f} % of the "
        f"moving samples at cruise.",
        "",
        "Cross-track error, sampled every navigation period (20 Hz) while moving. Total: ground-truth chassis vs "
        "the ordered path (the polyline of the order's nodes). Controller: the EKF estimate the vehicle drives on "
        "vs the same path; the difference between the two is localization error.",
        "",
        *tracking_table(probe),
        "",
        f"Node arrival, the ground-truth pose when the executor marks the node traversed (goal: 0 outside); "
        f"passed outside their range by the vehicle's own count (`nodes_passed_outside_deviation`): "
        f"{nav['nodes_passed_outside_deviation']} of {nav['nodes_traversed']}.",
        "",
        *arrival_table(probe),
        "",
        f"Goal (issue 4): total p95 under 5 cm at 1.0 m/s, every arrival within its deviation: p95 "
        f"{np.percentile(probe.total_m, 95) * 100:.1f} cm, {outside} of {len(probe.arrivals)} outside.",
        "",
        "Before decision 36 (same scenario, same tree otherwise): total p95 2.7 cm, max 7.5 cm (corners p95 3.9, "
        "max 7.5; 14.9 cm at the corner E0 with the EKF of that morning), and nodes driven through were marked at "
        "the edge of their 30 cm range (29.5 cm on ground truth). In `localization_a` (oil patches, "
        "`--scenario hil/scenarios/localization_a.yaml`): before p95 4.1 cm, 1 of 111 arrivals outside (31.7 cm "
        "of 30); after p95 3.3 cm, 0 of 111 (max 11.0 cm).",
        "",
        "Figure: `docs/figures/route_tracking.png`.",
    ]
    table = "\n".join(lines)
    print(table)
    figure = args.figure or (FIGURE if args.write else None)
    if figure is not None:
        plot(probe, figure)
        print(f"figure {figure}")
    if args.write:
        print(f"updated {write_section('route-tracking', 'Route tracking', table)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
