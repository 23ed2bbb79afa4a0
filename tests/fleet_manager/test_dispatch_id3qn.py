"""ID3QN dispatcher: state/action encoding, masking, the learned matching, SimHash, weights loading, short
training, the shipped model."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from fleet_manager.dispatch.des import Simulator, instance
from fleet_manager.dispatch.id3qn import (
    ACTION_DIM,
    BATCH_COST_FEATURE,
    DEFAULT_WEIGHTS,
    FORMAT_VERSION,
    GLOBAL_DIM,
    N_ACTIONS,
    DuelingQNet,
    Hyper,
    Id3qnStrategy,
    SimHash,
    State,
    WeightsError,
    action_slot,
    batch_matching,
    encode,
    greedy_return,
    load_weights,
    match_q,
    paper_reward,
    random_policy_return,
    save_weights,
    slot_action,
    train,
    training_instance,
)
from fleet_manager.dispatch.model import AgvView, Assignment, FloorView, Task, due_date_s
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR as SHOP
from fleet_manager.dispatch.strategies import BatchAssignment, NearestIdle


def _view(now_s: float = 100.0) -> tuple[FloorView, Task]:
    cap = SHOP.battery_capacity_as
    task = Task(7, now_s, 0, 5, 600.0, due_date_s(SHOP, now_s, 0, 5))
    agvs = (AgvView(0, 0, 0.0, 0.9 * cap, 0.0, 0.0, 0.0, cap),  # idle at the pick point, well charged
            AgvView(1, 3, now_s + 50.0, 0.9 * cap, 20.0, 10.0, 20.0, cap),  # busy 50 s more
            AgvView(2, 8, 0.0, 0.07 * cap, 0.0, 0.0, 0.0, cap))  # idle, low: reaches the station, not the task
    return FloorView(SHOP, now_s, (task,), agvs, ((now_s - 10.0, now_s + 30.0),)), task


def test_encoding_of_a_hand_made_view() -> None:
    view, task = _view()
    state, plans = encode(view, task)
    assert state.global_features.shape == (GLOBAL_DIM,) and state.action_features.shape == (N_ACTIONS, ACTION_DIM)
    g = state.global_features
    assert g[0] == pytest.approx((task.due_s - 100.0) / 300.0)
    assert g[1] == pytest.approx(SHOP.distances_m[0][5] / 50.0)
    assert g[4] == pytest.approx(30.0 / 120.0)  # the station is booked 30 s more
    assert g[5] == pytest.approx(3 / 5)
    f = state.action_features
    assert f[action_slot(0, False)][:5].tolist() == pytest.approx([1.0, 1.0, 0.0, 0.9, 0.0])
    assert f[action_slot(0, False)][6] == 0.0  # already at the pick point
    assert f[action_slot(1, True)][:5].tolist() == pytest.approx([1.0, 0.0, 0.5, 0.9, 1.0])
    plan = view.preview(view.agvs[1], task, True)
    assert f[action_slot(1, True)][5] == pytest.approx(plan.tardiness_s / 100.0)
    assert f[action_slot(1, True)][7] == pytest.approx(plan.unloaded_m / 50.0)
    # batch's cost (no-swap time to the pick point) on both slots of a vehicle, its gap to the best, its match
    busy_cost = view.preview(view.agvs[1], task, False).pick_arrival_s - 100.0
    assert f[action_slot(1, True)][BATCH_COST_FEATURE] == pytest.approx(busy_cost / 100.0)
    assert f[action_slot(1, False)][BATCH_COST_FEATURE] == pytest.approx(busy_cost / 100.0)
    assert f[action_slot(0, False)][BATCH_COST_FEATURE + 1] == 0.0  # vehicle 0 is batch's cheapest
    assert batch_matching(view, (task,)) == {7: 0}
    assert f[action_slot(0, True)][12] == 1.0 and f[action_slot(1, False)][12] == 0.0
    # vehicles 3 and 4 do not exist; vehicle 2 cannot go without a swap
    assert state.mask.tolist() == [True, True, True, True, False, True, False, False, False, False]
    assert not f[6:].any()
    assert set(plans) == set(np.flatnonzero(state.mask).tolist())
    claimed, _ = encode(view, task, frozenset({0}))
    assert not claimed.mask[:2].any() and claimed.mask[2:4].all()


def test_masking_never_picks_an_infeasible_action() -> None:
    view, task = _view()
    state, _ = encode(view, task)
    for seed in range(20):
        torch.manual_seed(seed)
        net = DuelingQNet()
        q = net(torch.from_numpy(state.global_features[None]), torch.from_numpy(state.action_features[None]),
                torch.from_numpy(state.mask[None]))[0]
        assert torch.isinf(q[~torch.from_numpy(state.mask)]).all()
        strategy = Id3qnStrategy(net=net)
        slot = strategy.choose(state)
        assert state.mask[slot]
    # a run of an untrained network commits only feasible plans: no forced swap, never below the threshold
    tasks, soc = instance(SHOP, 3, 80.0, 0, 60)
    result = Simulator(SHOP, tasks, soc).run(Id3qnStrategy(net=DuelingQNet()))
    assert result.forced_swaps == 0 and result.min_charge_as >= SHOP.reserve_as
    assert len(result.plans) == 60


def test_simhash_counts_codes() -> None:
    view, task = _view()
    a, _ = encode(view, task)
    b, _ = encode(view, task, frozenset({0, 1}))
    h = SimHash(GLOBAL_DIM + N_ACTIONS * ACTION_DIM, 20, seed=1)
    assert h.code(a) == h.code(a) and 0 <= h.code(a) < 2 ** 20
    assert h.code(a) != h.code(b)
    assert [h.visit(a) for _ in range(3)] == [1, 2, 3]
    assert h.visit(b) == 1
    assert h.bonus(a, 0.01) == pytest.approx(0.01 / 2.0)  # fourth visit
    assert h.bonus(b, 0.01) == pytest.approx(0.01 / np.sqrt(2.0))


def test_paper_reward_table() -> None:
    view, task = _view()
    on_time = view.preview(view.agvs[0], task, False)
    assert on_time.tardiness_s == 0.0 and paper_reward(on_time) == 20.0
    swapped = view.preview(view.agvs[2], task, True)
    assert paper_reward(swapped) == (10.0 if swapped.tardiness_s == 0.0 else -10.0)
    assert paper_reward(view.preview(view.agvs[2], task, False)) == -20.0  # below the threshold


def test_weights_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "none.pt"
    with pytest.raises(WeightsError, match=r"none\.pt"):
        load_weights(missing)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file at all")
    with pytest.raises(WeightsError, match=r"corrupt\.pt"):
        Id3qnStrategy(corrupt)
    wrong = tmp_path / "wrong.pt"
    state = DuelingQNet().state_dict()
    state["advantage.0.weight"] = torch.zeros(64, GLOBAL_DIM + ACTION_DIM + 3)
    torch.save({"format": FORMAT_VERSION, "hidden": 64, "state_dict": state}, wrong)
    with pytest.raises(WeightsError, match=r"wrong\.pt.*does not fit"):
        load_weights(wrong)
    good = tmp_path / "good.pt"
    save_weights(DuelingQNet(), good, {})
    assert isinstance(load_weights(good), DuelingQNet)
    old = tmp_path / "old.pt"  # format 1: the per-task network of the first ID3QN, 10 action features
    torch.save({"format": 1, "hidden": 64, "state_dict": state}, old)
    with pytest.raises(WeightsError, match=rf"old\.pt.*format {FORMAT_VERSION}"):
        load_weights(old)


def test_short_training_beats_a_random_policy() -> None:
    scenario = ((4, 100.0),)
    result = train(4, seed=5, n_tasks=80, hyper=Hyper(warmup_steps=64, eps_decay_frac=0.5), scenarios=scenario)
    assert result.steps > 250
    # the learned part of the advantage starts at zero (the untrained matching is batch's): training moved it
    assert result.net.advantage_linear.weight.abs().sum() > 0.0
    assert result.net.advantage[-1].weight.abs().sum() > 0.0
    tasks, soc = training_instance(SHOP, 4, 100.0, 12345, 80)
    random_returns = [random_policy_return(tasks, soc, seed) for seed in range(3)]
    learned = greedy_return(result.net, tasks, soc)
    assert learned > max(random_returns), (learned, random_returns)


def test_shipped_model_loads_and_dispatches() -> None:
    assert DEFAULT_WEIGHTS.is_file(), f"{DEFAULT_WEIGHTS} not shipped"
    assert DEFAULT_WEIGHTS.stat().st_size < 200_000
    strategy = Id3qnStrategy()
    view, _ = _view()
    chosen = strategy.assign(view)
    assert all(isinstance(a, Assignment) for a in chosen)
    assert {a.agv_id for a in chosen} <= {a.agv_id for a in view.idle()}  # only idle vehicles are committed
    tasks, soc = instance(SHOP, 4, 100.0, 0, 100)
    result = Simulator(SHOP, tasks, soc).run(strategy)
    assert len(result.plans) == 100 and result.forced_swaps == 0
    assert result.mean_tardiness_s < 60.0


def test_state_dataclass_is_what_the_buffer_stores() -> None:
    s = State(np.zeros(GLOBAL_DIM, np.float32), np.zeros((N_ACTIONS, ACTION_DIM), np.float32),
              np.ones(N_ACTIONS, bool))
    q = DuelingQNet()(torch.from_numpy(s.global_features[None]), torch.from_numpy(s.action_features[None]),
                      torch.from_numpy(s.mask[None]))
    assert q.shape == (1, N_ACTIONS) and torch.isfinite(q).all()


def test_matching_maximises_the_sum_of_q_and_takes_the_better_swap_choice() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        n_agvs, n_tasks = int(rng.integers(1, 6)), 0
        n_tasks = int(rng.integers(1, n_agvs + 1))
        q = rng.normal(size=(n_tasks, N_ACTIONS))
        q[:, 2 * n_agvs:] = -np.inf  # absent vehicles
        q[rng.random(q.shape) < 0.2] = -np.inf  # masked swap choices
        pairs = match_q(q, n_agvs)
        rows = [r for r, _ in pairs]
        agvs = [slot_action(s)[0] for _, s in pairs]
        assert rows == sorted(set(rows)) and len(set(agvs)) == len(agvs)
        assert all(np.isfinite(q[r, s]) and q[r, s] == max(q[r, 2 * (s // 2)], q[r, 2 * (s // 2) + 1])
                   for r, s in pairs)
        best = np.max(q[:, : 2 * n_agvs].reshape(n_tasks, n_agvs, 2), axis=2)
        brute = max((sum(best[r, c] for r, c in enumerate(cols) if np.isfinite(best[r, c])), cols)
                    for cols in itertools.permutations(range(n_agvs), n_tasks))
        assert sum(q[r, s] for r, s in pairs) == pytest.approx(brute[0])


def test_untrained_network_matches_like_batch_assignment() -> None:
    """The advantage is residual to batch's cost and its learned terms start at zero: the untrained matching is
    batch assignment's (up to ties), so whatever the trained one does differently is learned."""
    tasks, soc = instance(SHOP, 4, 100.0, 1, 120)
    untrained = Simulator(SHOP, tasks, soc).run(Id3qnStrategy(net=DuelingQNet()))
    batch = Simulator(SHOP, tasks, soc).run(BatchAssignment())
    assert untrained.mean_tardiness_s == pytest.approx(batch.mean_tardiness_s, rel=0.05)
    assert untrained.swaps == pytest.approx(batch.swaps, abs=2)


def test_shipped_policy_keeps_the_threshold_and_beats_nearest_idle() -> None:
    strategy = Id3qnStrategy()
    learned, nearest = [], []
    for index in range(2):
        tasks, soc = instance(SHOP, 3, 80.0, index, 200)
        result = Simulator(SHOP, tasks, soc).run(strategy)
        # the mask never lets a plan break the SoC threshold: nothing forced, never below Bc x Bl
        assert result.forced_swaps == 0 and result.min_charge_as >= SHOP.reserve_as
        learned.append(result.mean_tardiness_s)
        nearest.append(Simulator(SHOP, tasks, soc).run(NearestIdle()).mean_tardiness_s)
    assert sum(learned) < sum(nearest), (learned, nearest)
