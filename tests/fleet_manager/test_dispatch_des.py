"""The shop-floor discrete-event model: a hand-computed instance, the swap station's queue, the SoC threshold,
Poisson arrivals and determinism."""

from __future__ import annotations

import itertools
import statistics

import pytest

from fleet_manager.dispatch.des import Simulator, generate_tasks, instance
from fleet_manager.dispatch.model import Assignment, FloorView, Task, due_date_s
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR, Point, ShopFloor
from fleet_manager.dispatch.strategies import STRATEGIES, Miwt, NearestIdle

# Three stations and the swap station on a 10 m square; the vehicles start at the swap station (0, 10).
TINY = ShopFloor(stations=(Point("S0", 0.0, 0.0), Point("S1", 10.0, 0.0), Point("S2", 10.0, 10.0)),
                 swap_station=Point("SWAP", 0.0, 10.0))
EW_EMPTY_A = 11.4667  # (1310 * 0.007275 + 1.93645) A at Vml


def _task(shop: ShopFloor, task_id: int, arrival_s: float, pick: int, drop: int, payload_kg: float) -> Task:
    return Task(task_id, arrival_s, pick, drop, payload_kg, due_date_s(shop, arrival_s, pick, drop))


@pytest.mark.parametrize("strategy", [NearestIdle(), Miwt()])
def test_two_vehicles_three_tasks_by_hand(strategy: NearestIdle | Miwt) -> None:
    tasks = [_task(TINY, 0, 0.0, 0, 1, 200.0),   # due 0 + 3 * 10 m / 0.5 + 20 = 80
             _task(TINY, 1, 10.0, 2, 0, 400.0),  # due 10 + 3 * 20 / 0.5 + 20 = 150
             _task(TINY, 2, 30.0, 1, 2, 600.0)]  # due 30 + 3 * 10 / 0.5 + 20 = 110
    assert [t.due_s for t in tasks] == [80.0, 150.0, 110.0]
    result = Simulator(TINY, tasks, [1.0, 1.0]).run(strategy)
    t0, t1, t2 = result.plans
    # T0: AGV 0 (tie on distance, lowest id) drives 10 m (20 s), loads 20 s, 10 m loaded (20 s), unloads 20 s
    assert (t0.agv_id, t0.pick_arrival_s, t0.completion_s, t0.tardiness_s) == (0, 20.0, 80.0, 0.0)
    # T1 at 10 s: AGV 1 is the free one: 10 m to S2 -> 30 s, loaded 20 m (40 s) -> done at 110 s
    assert (t1.agv_id, t1.pick_arrival_s, t1.completion_s, t1.tardiness_s) == (1, 30.0, 110.0, 0.0)
    # T2 at 30 s: both busy; AGV 0 is free first (80 s) and already stands at S1: done 80 + 20 + 20 + 20 = 140
    assert (t2.agv_id, t2.start_s, t2.pick_arrival_s, t2.completion_s, t2.tardiness_s) == (0, 80.0, 80.0, 140.0, 30.0)
    assert result.mean_tardiness_s == pytest.approx(10.0)
    assert t0.unloaded_as == pytest.approx(20.0 * EW_EMPTY_A) and t2.unloaded_as == 0.0
    assert result.mean_unloaded_as == pytest.approx(2 * 20.0 * EW_EMPTY_A / 3)
    assert result.swaps == 0 and result.forced_swaps == 0


def test_swap_station_serves_one_vehicle_at_a_time() -> None:
    # Both vehicles start at the swap station just above the threshold: each task forces a swap first.
    tasks = [_task(TINY, 0, 0.0, 0, 1, 200.0), _task(TINY, 1, 1.0, 2, 0, 200.0)]
    result = Simulator(TINY, tasks, [0.051, 0.051]).run(NearestIdle())
    t0, t1 = result.plans
    assert t0.swap and t1.swap and result.forced_swaps == 0  # NearestIdle asked for them itself
    assert t0.swap_start_s == 0.0 and t1.swap_start_s == 120.0  # AGV 1 queues behind AGV 0
    assert t0.pick_arrival_s == 120.0 + 20.0 and t1.pick_arrival_s == 240.0 + 20.0
    assert t1.charge_after_as == pytest.approx(21600.0 - 20.0 * EW_EMPTY_A - 40.0 * (1510 * 0.007275 + 1.93645))


class NeverSwap:
    """Takes the oldest task on the least busy vehicle and never asks for a swap: the simulator must force one."""

    name = "never-swap"

    def assign(self, view: FloorView) -> list[Assignment]:
        if not view.pending:
            return []
        agv = min(view.agvs, key=lambda a: (a.busy_until_s, a.agv_id))
        return [Assignment(view.pending[0].task_id, agv.agv_id, swap=False)]


def test_no_vehicle_below_the_threshold() -> None:
    tasks, soc = instance(PAPER_SHOP_FLOOR, 3, 80.0, 0, 300)
    forced = Simulator(PAPER_SHOP_FLOOR, tasks, soc).run(NeverSwap())
    assert forced.forced_swaps == forced.swaps > 5
    assert forced.min_charge_as >= PAPER_SHOP_FLOOR.reserve_as
    for cls in STRATEGIES.values():
        r = Simulator(PAPER_SHOP_FLOOR, tasks, soc).run(cls())
        assert r.swaps > 5 and r.forced_swaps == 0
        assert r.min_charge_as >= PAPER_SHOP_FLOOR.reserve_as
        assert all(p.min_charge_as >= PAPER_SHOP_FLOOR.reserve_as for p in r.plans)


def test_poisson_arrivals_and_task_rule() -> None:
    tasks = generate_tasks(PAPER_SHOP_FLOOR, 20_000, 100.0, 7)
    gaps = [b.arrival_s - a.arrival_s for a, b in itertools.pairwise(tasks)]
    # Exp(mean 100 s): the mean of 20,000 gaps has std 0.71 s; its std equals its mean
    assert statistics.fmean(gaps) == pytest.approx(100.0, abs=2.5)
    assert statistics.stdev(gaps) == pytest.approx(100.0, rel=0.05)
    assert all(t.pick != t.drop for t in tasks)
    assert {t.payload_kg for t in tasks} == {200.0, 400.0, 600.0, 800.0, 1000.0}
    assert {t.pick for t in tasks} == set(range(12)) == {t.drop for t in tasks}
    t = tasks[0]
    d = PAPER_SHOP_FLOOR.distances_m[t.pick][t.drop]
    assert t.due_s == pytest.approx(t.arrival_s + 3.0 * d / 0.5 + 20.0)


def test_seeded_and_deterministic() -> None:
    a_tasks, a_soc = instance(PAPER_SHOP_FLOOR, 4, 100.0, 3, 200)
    b_tasks, b_soc = instance(PAPER_SHOP_FLOOR, 4, 100.0, 3, 200)
    assert a_tasks == b_tasks and a_soc == b_soc
    assert instance(PAPER_SHOP_FLOOR, 4, 100.0, 4, 200)[0] != a_tasks
    assert instance(PAPER_SHOP_FLOOR, 5, 100.0, 3, 200)[0] == a_tasks  # same task stream for every fleet size
    for cls in STRATEGIES.values():
        assert Simulator(PAPER_SHOP_FLOOR, a_tasks, a_soc).run(cls()) == Simulator(
            PAPER_SHOP_FLOOR, b_tasks, b_soc).run(cls())
