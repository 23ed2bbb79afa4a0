"""The navigation evaluation table (learning/eval_nav.py): its shape, its row order, the pairing of
episodes across methods, and the census of what a contact was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from learning import eval_nav
from learning.nav_env import NavBatch, evaluation_config
from learning.train_nav import EVAL_SEED

COLUMNS = ["layout", "method", "episodes", "success %", "collision %", "timeout %", "mean return",
           "path m (successes)", "energy", "smoothness"]


def test_two_episode_table_has_every_column_and_the_rows_in_order() -> None:
    methods = eval_nav.default_methods()
    assert [m.name for m in methods] == list(eval_nav.METHOD_ORDER)
    rows = eval_nav.run_table(methods, ["A"], episodes=2, show_progress=False, max_steps=80)
    assert [r.method for r in rows] == list(eval_nav.METHOD_ORDER)
    assert all(r.row is not None for r in rows)  # the hybrid row is measured now (decision 64)
    for r in rows:
        assert r.row is not None
        e = r.row
        assert e.episodes == 2 and e.layout == "A"
        assert math.isclose(e.success_pct + e.collision_pct + e.timeout_pct, 100.0)
        assert e.energy >= 0 and e.smoothness >= 0 and math.isfinite(e.mean_return)
    table = eval_nav.format_table(rows, methods).splitlines()
    assert [c.strip() for c in table[0].strip("|").split("|")] == COLUMNS
    body = [[c.strip() for c in line.strip("|").split("|")] for line in table[2:]]
    assert all(len(cells) == len(COLUMNS) for cells in body)
    ours = [cells[1] for cells in body if not cells[1].startswith("*")]
    assert ours == list(eval_nav.METHOD_ORDER)
    # the paper's rows sit right under the rows they compare with
    names = [cells[1] for cells in body]
    assert names[names.index("SAC differential") + 1] == "*seed 002 SAC (paper)*"
    assert names[names.index("DWA") + 1] == "*seed 002 DWA (paper)*"
    assert body[names.index("hybrid onboard")][2] == "2"
    averages = eval_nav.format_averages(rows)
    assert "| hybrid onboard | 1 |" in averages


def test_every_method_gets_the_same_episodes() -> None:
    methods = eval_nav.default_methods()
    rows = eval_nav.run_table([m for m in methods if m.name in ("SAC holonomic", "DWA")], ["B"], episodes=2,
                              show_progress=False, max_steps=40)
    assert len({r.starts_digest for r in rows}) == 1 and rows[0].starts_digest
    # the differential variant's episodes are the holonomic ones (its start yaw aside)
    starts = [eval_nav.episode_starts(_reset(v)) for v in ("holonomic", "differential")]
    assert np.array_equal(starts[0], starts[1])
    assert eval_nav.digest(starts[0]) == rows[0].starts_digest
    # and another seed gives other episodes: the fingerprint sees them
    other = NavBatch(evaluation_config("B", "holonomic"), 2, EVAL_SEED + 1)
    other.reset_all()
    assert eval_nav.digest(eval_nav.episode_starts(other)) != rows[0].starts_digest


def _reset(variant: str) -> NavBatch:
    batch = NavBatch(evaluation_config("B", variant), 2, EVAL_SEED)  # type: ignore[arg-type]
    batch.reset_all()
    return batch


def _one_person_at_the_bumper(walk_m_s: float) -> eval_nav._CensusBatch:
    """The vehicle standing at (10, 10) facing east, one person at its front bumper walking west, nobody else."""
    batch = eval_nav._CensusBatch(evaluation_config("D", "holonomic"), 1, EVAL_SEED)
    batch.reset_all()
    batch.ped_active[0], batch.peer_active[0] = False, False
    batch.pose[0], batch.vel[0] = (10.0, 10.0, 0.0), 0.0
    batch.ped_active[0, 0] = True
    batch.ped_pos[0, 0], batch.ped_vel[0, 0] = (10.0 + 0.4 + 0.2, 10.0), (-walk_m_s, 0.0)
    return batch


def test_contacts_are_told_apart_by_who_moved() -> None:
    batch = _one_person_at_the_bumper(1.0)  # walking into its bumper
    assert batch.collisions()[0]
    assert batch.classify_contact(0)["kind"] == "pedestrian into standing AGV"
    batch.vel[0] = (0.5, 0.0, 0.0)
    assert batch.classify_contact(0)["kind"] == "pedestrian closing faster"
    batch.ped_vel[0, 0] = (0.0, 1.0)  # crossing: the vehicle drives into the person
    assert batch.classify_contact(0)["kind"] == "AGV closing faster"
    batch.ped_active[0] = False
    batch.peer_active[0, 0], batch.peer_yaw[0, 0], batch.peer_pos[0, 0] = True, 0.0, (10.0 + 0.79, 10.0)
    batch.peer_blocked_s[0, 0] = 1.0  # standing, blocked by the vehicle
    assert batch.classify_contact(0)["kind"] == "AGV closing faster on a peer"
    batch.peer_active[0] = False
    batch.pose[0, 0] = 0.39  # through the west wall
    assert batch.classify_contact(0)["kind"] == "static"


def test_a_person_pushed_in_by_a_peer_is_told_from_one_walking_in() -> None:
    batch = _one_person_at_the_bumper(0.5)
    alone = batch.classify_contact(0)
    assert alone["kind"] == "pedestrian into standing AGV" and alone["peer_push_m_s2"] == 0.0
    # a peer right behind the person (its face 5 cm from them), driving at them and at the vehicle (west,
    # heading pi): it shoves the person in
    face_to_centre_m = float(batch.half_m[0]) + batch.config.pedestrian_radius_m
    batch.peer_active[0, 0], batch.peer_yaw[0, 0] = True, math.pi
    batch.peer_pos[0, 0] = (10.6 + face_to_centre_m + 0.05, 10.0)
    batch.peer_target[0, 0], batch.peer_speed[0, 0], batch.peer_blocked_s[0, 0] = 0, 0.6, 0.0
    batch.world.node_xy[0] = (2.0, 10.0)  # its target node, straight through the person and the vehicle
    pushed = batch.classify_contact(0)
    assert pushed["kind"] == "pedestrian into standing AGV"
    assert float(pushed["peer_push_m_s2"]) > eval_nav.PEER_PUSH_M_S2
    # the same peer 1 m further back: it repels from where it is (decision 72), too far to push the person in,
    # though it drives at them (nav-env/3 pushed from where it would be, and this was a shove)
    batch.peer_pos[0, 0] = (10.6 + face_to_centre_m + 1.05, 10.0)
    assert float(batch.classify_contact(0)["peer_push_m_s2"]) < eval_nav.PEER_PUSH_M_S2


def test_a_subset_of_methods_keeps_the_table_order_and_the_latency_has_its_own_section() -> None:
    methods = eval_nav.default_methods()
    picked = eval_nav.select_methods(methods, ["hybrid", "follower"])
    assert [m.name for m in picked] == ["route follower", "hybrid onboard"]  # the table's order, not the asked
    assert [m.name for m in eval_nav.select_methods(methods, ["DWA"])] == ["DWA"]  # a row's own name
    with pytest.raises(ValueError, match="hybrid"):  # an unknown name, answered with the known ones
        eval_nav.select_methods(methods, ["hybird"])
    rows = [eval_nav.MethodRow("route follower", "A", None, note="not run")]
    body = eval_nav.format_section(rows, picked, None, "agv eval nav", 1.0)
    assert eval_nav.LATENCY_SECTION[1] in body and "p99" not in body  # a pointer, no number measured here
    lat = eval_nav.Latency(10_000, 0.1, 0.5, 2.0, 0.12)
    section = eval_nav.format_latency_section(lat, "agv eval nav --latency-only", (0.5, 0.4, 0.3))
    assert "`.venv/bin/agv eval nav --latency-only`" in section and "p99 0.500 ms" in section
    assert "0.50 / 0.40 / 0.30" in section
