"""Node arrival and route tracking in the lockstep SIL, against the plant's ground truth: the first 45 s of
hil/scenarios/tracking_a.yaml (one MX-1 in warehouse A at 1.0 m/s: a pick with a reversal, a drop, and the
corner at E0 that the follower once swung 15 cm wide of). bench/route_tracking.py measures the full run."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from hil.scenario import SCENARIOS_DIR, load_scenario
from hil.sil_bench import AgvRig, SilBench
from interfaces.rates import RATES
from interfaces.vda5050 import Node
from onboard.order_executor import DEFAULT_DEVIATION_THETA_RAD, DEFAULT_DEVIATION_XY_M

pytestmark = pytest.mark.slow

RUN_S = 45.0
NAV_PERIOD_US = RATES["navigation"].period_us


@dataclass
class Probe:
    """Ground truth at each node traversal, and its distance from the ordered path every navigation period."""

    rig: AgvRig
    held: list[Node] = field(default_factory=list)
    # node, xy error (m), allowed xy (m), heading error (rad) or None, allowed heading (rad) or None
    arrivals: list[tuple[Node, float, float, float | None, float | None]] = field(default_factory=list)
    cross_track_m: list[float] = field(default_factory=list)

    def before_navigation(self, now_us: int) -> None:
        if now_us % NAV_PERIOD_US == 0:
            self.held = list(self.rig.computer.executor.nodes)

    def after_navigation(self, _now_us: int) -> None:
        computer, body = self.rig.computer, self.rig.firmware.body
        still = {id(n) for n in computer.executor.nodes}
        for node in self.held:
            p = node.node_position
            if id(node) in still or p is None:
                continue
            theta_error = allowed_theta = None
            if p.theta is not None:
                theta_error = abs(math.remainder(body.yaw_rad - p.theta, math.tau))
                allowed_theta = p.allowed_deviation_theta if p.allowed_deviation_theta is not None \
                    else DEFAULT_DEVIATION_THETA_RAD
            self.arrivals.append((node, math.hypot(body.x_m - p.x, body.y_m - p.y),
                                  p.allowed_deviation_xy or DEFAULT_DEVIATION_XY_M, theta_error, allowed_theta))
        if computer.accepted_routes and computer.follower.active and math.hypot(*body.velocity_world) > 0.05:
            route = np.asarray(computer.accepted_routes[-1])
            last = len(route) - len(computer.executor.nodes) - 1  # the node last traversed
            here = np.array([body.x_m, body.y_m])
            distances = []
            for j in range(max(last - 1, 0), min(last + 2, len(route) - 1)):
                a, ab = route[j], route[j + 1] - route[j]
                t = float(np.clip((here - a) @ ab / float(ab @ ab), 0.0, 1.0))
                distances.append(float(np.hypot(*(here - a - t * ab))))
            self.cross_track_m.append(min(distances))


@pytest.fixture(scope="module")
def tracking_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    scenario = load_scenario(SCENARIOS_DIR / "tracking_a.yaml")
    bench = SilBench(scenario, db_path=tmp_path_factory.mktemp("tracking") / "fleet.sqlite")
    try:
        probe = Probe(bench.rig("agv1"))
        # Estimation runs just before navigation at each navigation instant (the rate table's order).
        bench.scheduler.add("estimation", "test.probe", probe.before_navigation)
        bench.scheduler.add("navigation", "test.probe", probe.after_navigation)
        bench.run(until_s=RUN_S)
        yield {"probe": probe, "nav": probe.rig.computer.nav, "tasks_done": bench.tasks_done()}
    finally:
        bench.close()


def test_every_node_is_reached_within_its_deviation_on_ground_truth(tracking_run: dict[str, Any]) -> None:
    probe: Probe = tracking_run["probe"]
    assert tracking_run["tasks_done"] == 1  # PW0 -> PE0 done, on the way to the second pick
    stops = [a for a in probe.arrivals if a[0].node_position is not None and a[0].node_position.theta is not None]
    through = [a for a in probe.arrivals if a not in stops]
    assert [a[0].node_id for a in stops] == ["PW0", "PE0"]  # pick and drop
    assert len(through) >= 8
    for node, xy_m, allowed_xy_m, theta_rad, allowed_theta_rad in probe.arrivals:
        assert xy_m <= allowed_xy_m, f"{node.node_id}: {xy_m:.3f} m from the node, {allowed_xy_m} allowed"
        if theta_rad is not None and allowed_theta_rad is not None:
            assert theta_rad <= allowed_theta_rad, node.node_id
    # A node driven through counts where the vehicle passes it, not on the edge of its range (30 cm).
    assert max(a[1] for a in through) < 0.5 * min(a[2] for a in through)
    # The stops are reached well inside their 5 cm, so the estimate's error has room.
    assert max(a[1] for a in stops) < 0.02
    assert tracking_run["nav"].nodes_passed_outside_deviation == 0


def test_ground_truth_stays_on_the_ordered_path(tracking_run: dict[str, Any]) -> None:
    errors = np.array(tracking_run["probe"].cross_track_m)
    assert errors.size > 400  # most of the 45 s is driving
    assert np.percentile(errors, 95) < 0.05
    assert errors.max() < 0.06  # corners are cut by design (up to 6 cm); not swung wide
