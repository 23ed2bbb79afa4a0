"""Navigation transfer (issue 5): the same policies on the same seeded Layout A episodes in the fast environment
(learning/nav_env.py) and in the lockstep PyBullet SIL with CAN in the loop (hil/nav_episode.py), side by side.

    .venv/bin/python bench/nav_transfer.py [--episodes 30] [--jobs 2] [--methods hybrid,follower,sac] [--write]

Episode i is seed i: `NavBatch(evaluation_config("A", "holonomic"), 1, seed=i)` draws it (route of 1-3 hops,
start pose, 5 pedestrians, 3 peer AGVs, scanner noise 0.02 m); the fast environment runs it with the fast
environment's controller of the method, and the SIL the same start, route, pedestrian positions and peers
(node, target, speed) with the onboard stack choosing the twist. Metrics as `agv eval nav` (success,
collision, timeout %, path length over successes) plus energy and smoothness, here both from the realised
body twist at 10 Hz (the fast environment's state, the plant's ground truth), so that the two columns mean
the same thing; the fast environment's own command-based figures (Table 3's) are printed beside them.

Methods:
- hybrid: onboard, the navigation node with models/nav_sac_residual.pt over the route follower, under the
  supervisor; fast env, learning.follower_controller.HybridController with the same weights;
- follower: onboard, the route follower (navigation mode "follower"); fast env, FollowerController;
- sac: onboard, the navigation node with models/nav_sac_holonomic.pt; fast env, its mean action.

--write replaces the "nav-transfer" section of BENCHMARKS.md and writes docs/figures/nav_transfer.png and the
episodes' figures to bench/results/nav_transfer.json.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: benches run headless
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from tqdm import tqdm  # type: ignore[import-untyped]

from hil.nav_episode import NavEpisodeResult, NavEpisodeSpec, PeerStart, run_nav_episode
from learning.eval_nav import follower_act, policy_act
from learning.follower_controller import HybridController
from learning.nav_env import NavBatch, evaluation_config
from onboard.nav_guard import GUARD_CHOICES, choice_name
from onboard.nav_node import NavigationConfig
from onboard.nav_policy import SLOT_VX, SLOT_VY, SLOT_YAW_RATE, load_policy
from tools.benchmarks_md import write_section

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
FIGURE = ROOT / "docs" / "figures" / "nav_transfer.png"
RESULTS = ROOT / "bench" / "results" / "nav_transfer.json"
LAYOUT = "A"
FloatArray = npt.NDArray[np.float64]
Act = Callable[[NavBatch, npt.NDArray[np.float32]], FloatArray]
FAST_GUARD: Counter[str] = Counter()  # the fast env hybrid's guard, over its episodes (steps, replaced, choices)


@dataclass(frozen=True)
class Method:
    key: str
    label: str
    navigation: NavigationConfig  # the onboard side
    fast_env: Callable[[], Act]  # the fast environment's controller of the same method


def _hybrid_act() -> Act:
    limits = NavBatch(evaluation_config(LAYOUT, "holonomic")).vehicle.limits
    policy = load_policy(MODELS / "nav_sac_residual.pt", limits, "residual")
    controller = HybridController(policy.action)

    def act(batch: NavBatch, obs: npt.NDArray[np.float32]) -> FloatArray:
        twist = np.asarray(controller.act(batch))
        guard = controller.guard.guard if controller.guard is not None else None
        if guard is not None:  # what the guard did, counted as the onboard node counts it
            FAST_GUARD["steps"] += 1
            FAST_GUARD["replaced"] += int(not guard.last_kept[0])
            FAST_GUARD[choice_name(int(guard.last_choice[0]), bool(guard.last_kept[0]), bool(guard.last_warned[0]),
                                   bool(guard.last_backing[0]))] += 1
        return twist
    return act


def _follower() -> Act:
    act = follower_act()
    if act is None:
        raise RuntimeError("learning.follower_controller does not import")
    return act


METHODS = {
    "hybrid": Method("hybrid", "hybrid onboard (residual SAC + follower)",
                     NavigationConfig(mode="policy", weights=MODELS / "nav_sac_residual.pt"), _hybrid_act),
    "follower": Method("follower", "route follower", NavigationConfig(), _follower),
    "sac": Method("sac", "SAC holonomic", NavigationConfig(mode="policy", weights=MODELS / "nav_sac_holonomic.pt"),
                  lambda: policy_act(MODELS / "nav_sac_holonomic.pt", "holonomic")),
}


@dataclass
class Episode:
    """One episode's figures in either environment."""

    seed: int
    outcome: str
    steps: int
    path_length_m: float
    energy: float  # sum of |v|^2 + w^2 of the realised body twist at 10 Hz
    smoothness: float  # sum of |dvx| + |dvy| + |dw| of the realised body twist at 10 Hz
    command_energy: float = math.nan  # the fast environment's own (of the command)
    command_smoothness: float = math.nan
    collision_with: str | None = None
    wall_s: float = 0.0


# -- episodes ---------------------------------------------------------------------------------------------------

def episode_batch(seed: int) -> NavBatch:
    batch = NavBatch(evaluation_config(LAYOUT, "holonomic"), 1, seed)
    batch.reset_all()
    return batch


def spec_from_batch(batch: NavBatch, seed: int) -> NavEpisodeSpec:
    """The fast environment's episode 0 of `batch` (just reset) as an SIL episode."""
    ids = list(batch.world.layout.nodes)
    route = tuple(ids[int(k)] for k in batch.route[0, :batch.route_len[0]])
    peds = tuple((float(x), float(y)) for (x, y), on in zip(batch.ped_pos[0], batch.ped_active[0], strict=True) if on)
    peers = tuple(PeerStart(ids[int(batch.peer_prev[0, k])], ids[int(batch.peer_target[0, k])],
                            float(batch.peer_speed[0, k])) for k in range(batch.max_peers) if batch.peer_active[0, k])
    x, y, yaw = (float(v) for v in batch.pose[0])
    cfg = batch.config
    return NavEpisodeSpec(seed, route, (x, y, yaw), peds, peers, layout=batch.world.layout.name,
                          scanner_noise_m=float(batch.noise_m[0]), max_steps=cfg.max_steps,
                          goal_tolerance_m=cfg.goal_tolerance_m)


def run_fast_episode(act: Act, seed: int) -> Episode:
    t0 = time.perf_counter()
    batch = NavBatch(evaluation_config(LAYOUT, "holonomic"), 1, seed)
    obs = batch.reset_all()
    lim = batch.act
    energy = smooth = 0.0
    previous = np.zeros(3)
    while True:
        res = batch.step_twist(act(batch, obs))
        last = res.final_obs[0]  # before any reset: the state at the end of this step
        v = np.array([last[SLOT_VX] * lim.max_speed_m_s, last[SLOT_VY] * lim.max_speed_m_s,
                      last[SLOT_YAW_RATE] * lim.max_yaw_rate_rad_s], dtype=np.float64)
        energy += float((v**2).sum())
        smooth += float(np.abs(v - previous).sum())
        previous = v
        if 0 in res.episodes:
            m = res.episodes[0]
            return Episode(seed, m.outcome, m.steps, m.path_length_m, energy, smooth, m.energy, m.smoothness,
                           wall_s=time.perf_counter() - t0)
        obs = res.obs


def _sil_job(job: tuple[str, NavEpisodeSpec]) -> tuple[str, NavEpisodeResult]:
    key, spec = job
    return key, run_nav_episode(spec, METHODS[key].navigation)


def sil_episode(r: NavEpisodeResult) -> Episode:
    return Episode(r.seed, r.outcome, r.steps, r.path_length_m, r.energy, r.smoothness,
                   collision_with=r.collision_with, wall_s=r.wall_s)


# -- figures ----------------------------------------------------------------------------------------------------

@dataclass
class Row:
    episodes: int
    success_pct: float
    collision_pct: float
    timeout_pct: float
    path_m: float  # over successes
    energy: float
    smoothness: float
    command_energy: float
    command_smoothness: float


def summarise(eps: list[Episode]) -> Row:
    n = len(eps)
    count = Counter(e.outcome for e in eps)
    paths = [e.path_length_m for e in eps if e.outcome == "success"]
    return Row(n, 100.0 * count["success"] / n, 100.0 * count["collision"] / n, 100.0 * count["timeout"] / n,
               float(np.mean(paths)) if paths else math.nan, float(np.mean([e.energy for e in eps])),
               float(np.mean([e.smoothness for e in eps])), float(np.mean([e.command_energy for e in eps])),
               float(np.mean([e.command_smoothness for e in eps])))


def _f(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2f}"


def format_table(results: dict[str, dict[str, list[Episode]]]) -> str:
    lines = ["| method | environment | episodes | success % | collision % | timeout % | path m (successes) | "
             "energy | smoothness | same outcome |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for key, envs in results.items():
        fast, sil = envs["fast"], envs["sil"]
        same = sum(a.outcome == b.outcome for a, b in zip(fast, sil, strict=True))
        for env, eps in (("fast env", fast), ("PyBullet SIL (CAN)", sil)):
            r = summarise(eps)
            extra = f" (command: {r.command_energy:.2f})" if env == "fast env" else ""
            extra_s = f" (command: {r.command_smoothness:.2f})" if env == "fast env" else ""
            lines.append(f"| {METHODS[key].label} | {env} | {r.episodes} | {r.success_pct:.1f} "
                         f"| {r.collision_pct:.1f} | {r.timeout_pct:.1f} | {_f(r.path_m)} | {r.energy:.2f}{extra} "
                         f"| {r.smoothness:.2f}{extra_s} | {same}/{len(fast)} |")
    return "\n".join(lines)


def format_collisions(results: dict[str, dict[str, list[Episode]]]) -> str:
    parts = []
    for key, envs in results.items():
        hits = Counter(_kind(e.collision_with) for e in envs["sil"] if e.outcome == "collision")
        if hits:
            parts.append(f"{METHODS[key].label}: " + ", ".join(f"{k} {v}" for k, v in sorted(hits.items())))
    return "; ".join(parts) if parts else "none"


def _kind(name: str | None) -> str:
    """'shelf S3' -> 'shelf', 'peer2' -> 'peer', 'pedestrian 4' -> 'pedestrian'."""
    if not name:
        return "?"
    word = name.split()[0]
    return word.rstrip("0123456789") or word


def plot(results: dict[str, dict[str, list[Episode]]], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    keys = list(results)
    x = np.arange(len(keys))
    width = 0.38
    colours = {"success": "#3a923a", "collision": "#c03d3e", "timeout": "#999999"}
    for j, env in enumerate(("fast", "sil")):
        bottom = np.zeros(len(keys))
        for outcome, colour in colours.items():
            vals = np.array([100.0 * sum(e.outcome == outcome for e in results[k][env]) / len(results[k][env])
                             for k in keys])
            axes[0].bar(x + (j - 0.5) * width, vals, width * 0.95, bottom=bottom, color=colour,
                        label=outcome if j == 0 else None, hatch="" if env == "fast" else "//", edgecolor="white")
            bottom += vals
    axes[0].set_xticks(x, [METHODS[k].label.split(" (")[0] for k in keys])
    axes[0].set_ylabel("episodes %")
    axes[0].set_title("outcomes: left bar fast env, right bar (hatched) PyBullet SIL")
    axes[0].set_ylim(0, 118)  # room for the legend above the bars
    axes[0].legend(loc="upper center", ncols=3, fontsize=8)
    for k in keys:
        fast = {e.seed: e for e in results[k]["fast"] if e.outcome == "success"}
        pairs = [(fast[e.seed].path_length_m, e.path_length_m) for e in results[k]["sil"]
                 if e.outcome == "success" and e.seed in fast]
        if pairs:
            a = np.array(pairs)
            axes[1].scatter(a[:, 0], a[:, 1], s=18, label=METHODS[k].label.split(" (")[0])
    lim = axes[1].get_xlim()[1] if axes[1].collections else 10.0
    axes[1].plot([0, lim], [0, lim], color="black", lw=0.8, ls="--")
    axes[1].set_xlabel("path m, fast env")
    axes[1].set_ylabel("path m, PyBullet SIL")
    axes[1].set_title("path length, episodes won in both")
    axes[1].legend(fontsize=8)
    fig.suptitle("Navigation transfer, Layout A, same seeded episodes (5 pedestrians, 3 peer AGVs)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- main -------------------------------------------------------------------------------------------------------

def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2, help="SIL episodes run in this many processes")
    parser.add_argument("--methods", default="hybrid,follower,sac", help=f"comma-separated of {list(METHODS)}")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    keys = [k.strip() for k in args.methods.split(",") if k.strip()]
    unknown = [k for k in keys if k not in METHODS]
    if unknown:
        parser.error(f"unknown methods {unknown}: expected some of {list(METHODS)}")
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    t_start = time.perf_counter()
    specs = {s: spec_from_batch(episode_batch(s), s) for s in seeds}
    results: dict[str, dict[str, list[Episode]]] = {k: {"fast": [], "sil": []} for k in keys}
    for k in keys:
        act = METHODS[k].fast_env()
        results[k]["fast"] = [run_fast_episode(act, s) for s in tqdm(seeds, desc=f"fast env {k}", unit="ep")]
    jobs = [(k, specs[s]) for k in keys for s in seeds]
    sil: dict[tuple[str, int], NavEpisodeResult] = {}
    bar = tqdm(total=len(jobs), desc="PyBullet SIL", unit="ep")
    if args.jobs > 1:
        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for key, r in pool.imap_unordered(_sil_job, jobs):
                sil[(key, r.seed)] = r
                bar.update(1)
                bar.set_postfix_str(f"{key} {r.seed}: {r.outcome}")
    else:
        for job in jobs:
            key, r = _sil_job(job)
            sil[(key, r.seed)] = r
            bar.update(1)
            bar.set_postfix_str(f"{key} {r.seed}: {r.outcome}")
    bar.close()
    for k in keys:
        results[k]["sil"] = [sil_episode(sil[(k, s)]) for s in seeds]
    wall_s = time.perf_counter() - t_start
    sim_s = sum(r.sim_s for r in sil.values())
    sil_wall_s = sum(r.wall_s for r in sil.values())
    misses = sum((r.navigation_policy or {}).get("budget_misses", 0) for r in sil.values())
    exceptions = sum((r.navigation_policy or {}).get("exceptions", 0) for r in sil.values())
    inferences = sum((r.navigation_policy or {}).get("inferences", 0) for r in sil.values())
    table = format_table(results)
    sil_guard: Counter[str] = Counter()
    for r in sil.values():
        g = (r.navigation_policy or {}).get("guard")
        if g:
            sil_guard.update({"steps": g["steps"], "replaced": g["replaced"], **g["choices"]})
    guard_line = ""
    if "hybrid" in keys:
        def share(c: Counter[str]) -> str:
            n = max(c["steps"], 1)
            return (f"{c['steps']} decisions, {100 * c['replaced'] / n:.1f} % changed ("
                    + ", ".join(f"{k} {100 * c[k] / n:.1f} %" for k in GUARD_CHOICES) + ")")
        guard_line = (f" The hybrid's predictive guard (`onboard/nav_guard.py`, one copy in both environments, "
                      f"decision 64): fast env {share(FAST_GUARD)}; SIL {share(sil_guard)}.")
    command = "python bench/nav_transfer.py " + " ".join(a for a in sys.argv[1:])
    body = "\n".join([
        f"Command: `.venv/bin/{command.strip()}` (wall time {wall_s:.0f} s on the shared 2-core machine; "
        f"{len(sil)} SIL episodes, {sim_s:.0f} s simulated in {sil_wall_s:.0f} s of episode wall time, "
        f"real-time factor {sim_s / sil_wall_s:.1f} per process).",
        "",
        f"Layout A, episodes = seeds {seeds[0]}..{seeds[-1]}, each drawn by the fast environment "
        "(`NavBatch(evaluation_config('A', 'holonomic'), 1, seed)`: a 1-3 hop route, the start pose, 5 pedestrians, "
        "3 peer AGVs, scanner noise 0.02 m) and played in both: in the fast environment with its controller, in "
        "the lockstep PyBullet SIL (`hil/nav_episode.py`) with the real onboard stack on CAN (the navigation node "
        "or the route follower choosing the twist, the motion layer and the supervisor below it, the firmware's "
        "drives, IMU and scanner), the route sent as one VDA 5050 move order. SIL pedestrians are the plant's crowd "
        "placed at the drawn positions (then walking under the plant's social force model, not the fast env's); "
        "peers are kinematic boxes patrolling as the fast env's. Outcomes from the plant's ground truth and "
        "contacts (decision in docs/decisions.md): any contact of the chassis after the order is a collision, "
        "the centre within 0.3 m of the last node a success, else a timeout at 500 steps of 100 ms. Energy and "
        "smoothness are of the realised body twist at 10 Hz in both columns (sum of |v|^2 + w^2; sum of "
        "|dvx| + |dvy| + |dw|); the fast env's command-based figures (Table 3's measure) in brackets. "
        "'same outcome': the episodes with the same outcome in both environments. The supervisor's protective "
        "field is part of the onboard stack, so it acts under every method in the SIL; in the fast env only the "
        "follower and the hybrid carry a stop layer (SAC holonomic none).",
        "",
        table,
        "",
        f"SIL collisions by what was hit: {format_collisions(results)}. Navigation node: {inferences} inferences, "
        f"{misses + exceptions} fell back to the follower ({misses} past the budget on this loaded machine, "
        f"{exceptions} exceptions).{guard_line}",
        "",
        "![navigation transfer](docs/figures/nav_transfer.png)",
    ])
    print(body)
    if args.write:  # a quick look (a few episodes) leaves the last full run's files alone
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps({k: {env: [asdict(e) for e in eps] for env, eps in v.items()}
                                       for k, v in results.items()}, indent=1), encoding="utf-8")
        plot(results, FIGURE)
        print(f"updated {write_section('nav-transfer', 'Navigation transfer to the PyBullet SIL', body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
