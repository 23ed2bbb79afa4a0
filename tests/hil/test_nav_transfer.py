"""Navigation episodes in the lockstep SIL (hil/nav_episode.py, bench/nav_transfer.py): outcomes and metrics come
from the plant's ground truth and contacts, with the real onboard stack driving over CAN."""

from __future__ import annotations

import math

import pytest

from hil.nav_episode import NavEpisodeSpec, PeerStart, run_nav_episode
from hil.scenario import LAYOUTS_DIR
from interfaces.layout import load_layout
from onboard.nav_node import NavigationConfig

pytestmark = pytest.mark.slow

LAYOUT = load_layout(LAYOUTS_DIR / "warehouse_a.yaml")
FOLLOWER = NavigationConfig()


def _xy(node: str) -> tuple[float, float]:
    n = LAYOUT.nodes[node]
    return n.x_m, n.y_m


def test_a_reached_goal_is_a_success_with_the_path_the_chassis_drove() -> None:
    # SL1 -> SL2 is 2.0 m along the south lane; the start is drawn off the node as the fast env draws it.
    spec = NavEpisodeSpec(seed=4, route=("SL1", "SL2"), start_pose=(8.05, 3.45, 0.2), max_steps=100)
    r = run_nav_episode(spec, FOLLOWER)
    assert r.outcome == "success"
    assert r.steps < spec.max_steps
    gx, gy = _xy("SL2")
    last_x, last_y = r.trajectory[-1]
    assert math.hypot(last_x - gx, last_y - gy) == pytest.approx(r.final_distance_m)
    assert r.final_distance_m < spec.goal_tolerance_m
    # the chassis drove from within 0.3 m of the goal's far side: 2.0 m less the tolerance, plus a little sway
    assert 1.6 < r.path_length_m < 2.4
    assert r.energy > 0.0 and r.smoothness > 0.0
    assert r.collision_with is None


def test_a_contact_in_the_plant_is_a_collision() -> None:
    # A person put where the front of the standing chassis is (0.4 m half length, 0.25 m radius): the plant's
    # first contact ends the episode, whatever the navigation would have done.
    spec = NavEpisodeSpec(seed=4, route=("SL1", "SL2"), start_pose=(8.0, 3.5, 0.0),
                          pedestrians_xy_m=((8.5, 3.5),), max_steps=30)
    r = run_nav_episode(spec, FOLLOWER)
    assert r.outcome == "collision"
    assert r.collision_with is not None and r.collision_with.startswith("pedestrian")
    assert r.steps <= 2
    assert r.path_length_m < 0.05


def test_out_of_steps_is_a_timeout_and_peers_patrol_meanwhile() -> None:
    # 1 s for a 4 m route; a peer on the east aisle sets off west at 0.5 m/s when the clock starts.
    spec = NavEpisodeSpec(seed=5, route=("SL1", "SL2", "SL3"), start_pose=(8.0, 3.5, 0.0),
                          peers=(PeerStart("E1", "PE1", 0.5),), max_steps=10)
    r = run_nav_episode(spec, FOLLOWER)
    assert r.outcome == "timeout"
    assert r.steps == spec.max_steps
    assert r.final_distance_m > 3.0
    (px, py), = r.peer_positions_m
    ex, ey = _xy("E1")
    assert py == pytest.approx(ey)
    assert ex - px == pytest.approx(0.5 * 1.0, abs=0.03)  # 1 s at 0.5 m/s, toward PE1 (west)


def test_the_hybrid_onboard_runs_the_predictive_guard_on_the_site_map() -> None:
    # The residual policy over the follower with a person standing in the south lane ahead: the node's guard
    # (the fast environment's code, onboard/nav_guard.py) gets the scanner's frames and the onboard's layout,
    # and counts what it did in the node's summary.
    repo = LAYOUTS_DIR.parents[1]
    hybrid = NavigationConfig(mode="policy", weights=repo / "models" / "nav_sac_residual.pt")
    spec = NavEpisodeSpec(seed=4, route=("SL1", "SL2", "SL3"), start_pose=(8.0, 3.5, 0.0),
                          pedestrians_xy_m=((10.6, 3.5),), max_steps=40)
    r = run_nav_episode(spec, hybrid)
    nav = r.navigation_policy
    assert nav is not None and nav["variant"] == "residual"
    guard = nav["guard"]
    assert guard is not None, "the hybrid drove unguarded: the node got no site map"
    assert 0 < guard["steps"] <= nav["decisions"]
    assert sum(guard["choices"].values()) == guard["steps"]
    assert guard["replaced"] == guard["steps"] - guard["choices"]["proposal"]
    assert guard["warnings"] > 0  # the person ahead in the warning field capped the speed
    assert r.outcome != "collision"
