"""`agv eval nav`: issue 5's navigation table in the shape of seed 002's Table 3, and the policy's latency.

Every method runs the same seeded episodes (paired): per layout one `NavBatch` of `episodes` environments
from `learning.train_nav.EVAL_SEED` at the seed's maximum density (`evaluation_config`: 5 pedestrians, 3
peer AGVs, scanner noise 0.02 m), the first episode of each environment counted. The episodes' starts
(route, start position, pedestrians, peers, scanner noise) are fingerprinted after the reset and must be
the same for every method of a layout (`run_table` raises otherwise). The differential variant draws its
start yaw over the full circle where the holonomic one draws it about the node heading (nav_env), from
the same random stream, so everything else is the same episode.

Methods (rows, in this order):
- SAC holonomic, SAC differential: the shipped weights (models/nav_sac_<variant>.pt), the mean action;
- DWA: learning/dwa.py on the holonomic vehicle;
- route follower: learning/follower_controller.py (route law + stop-on-obstacle), holonomic;
- hybrid onboard: learning/follower_controller.HybridController as the onboard node runs it: the route
  follower, the shipped residual (models/nav_sac_residual.pt, trained with the guard in its loop, decision
  68), the predictive guard (scan tracking, constant-velocity prediction, time-to-collision
  slow/stop/sidestep, the warning field, the progress watchdog) and the stop layer, holonomic;
- follower + guard: the same with the residual held at zero (what the learned correction adds or costs).

Controllers act on the batch's last observation (the scan inside it), so no method draws the batch's
random stream a second time and the crowd's random choices stay the same draws for every method.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from tqdm import tqdm  # type: ignore[import-untyped]

from interfaces.vehicle import load_vehicle
from learning.dwa import DwaController
from learning.nav_env import (
    ENV_VERSION,
    EpisodeMetrics,
    NavBatch,
    NavEnvConfig,
    boxes_overlap,
    evaluation_config,
    point_box_distance_m,
)
from learning.train_nav import EVAL_LAYOUTS, EVAL_SEED, EvalRow, summarise
from onboard.nav_policy import BEAM_COUNT, Variant, load_policy

FloatArray = npt.NDArray[np.float64]
ObsArray = npt.NDArray[np.float32]
Act = Callable[[NavBatch, ObsArray], FloatArray]  # (batch, its last observations) -> body twists (N, 3)

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
METHOD_ORDER = ("SAC holonomic", "SAC differential", "DWA", "route follower", "hybrid onboard", "follower + guard")
# Short names for `agv eval nav --methods` (a subset of the rows, in METHOD_ORDER).
METHOD_KEYS = {"sac-holonomic": "SAC holonomic", "sac-differential": "SAC differential", "dwa": "DWA",
               "follower": "route follower", "hybrid": "hybrid onboard", "guarded-follower": "follower + guard"}
TABLE_SECTION = ("nav-eval", "Local navigation (seed 002, Table 3)")  # BENCHMARKS.md section: name, heading
LATENCY_SECTION = ("nav-latency", "Navigation inference latency")

# Seed 002, Table 3 (100 episodes per layout, 5 pedestrians, 3 AGVs): success, collision, timeout %,
# mean reward, path m, energy, smoothness. Its SAC is differential drive trained 1e6 steps on Layout A;
# its DWA ran ROS parameters on the ground-truth occupancy map.
PAPER_TABLE3: dict[tuple[str, str], tuple[float, float, float, float, float, float, float]] = {
    ("SAC", "A"): (78.0, 3.0, 19.0, 100.43, 15.22, 14.43, 25.08),
    ("SAC", "B"): (80.0, 1.0, 19.0, 107.29, 15.63, 13.69, 24.70),
    ("SAC", "C"): (80.0, 1.0, 19.0, 107.61, 15.70, 13.72, 24.72),
    ("SAC", "D"): (66.0, 1.0, 33.0, 81.96, 15.63, 13.40, 26.15),
    ("DWA", "A"): (0.0, 1.0, 99.0, 64.11, 31.34, 7.99, 16.81),
    ("DWA", "B"): (0.0, 0.0, 100.0, 66.81, 31.83, 8.16, 17.04),
    ("DWA", "C"): (0.0, 0.0, 100.0, 67.16, 31.89, 8.20, 17.03),
    ("DWA", "D"): (0.0, 36.0, 64.0, 23.58, 23.45, 6.91, 11.82),
}
PAPER_LABEL = {"SAC": "seed 002 SAC (paper)", "DWA": "seed 002 DWA (paper)"}


@dataclass(frozen=True)
class Method:
    name: str
    variant: Variant
    make: Callable[[], Act] | None  # None: pending (the row is printed as such)
    pending: str = ""  # why, for a pending row
    paper: str | None = None  # key into PAPER_TABLE3 of the paper's row to print beside it


@dataclass
class MethodRow:
    method: str
    layout: str
    row: EvalRow | None  # None: pending
    starts_digest: str = ""
    wall_s: float = 0.0
    note: str = ""


# -- methods ------------------------------------------------------------------------------------------------

def policy_act(weights: Path, variant: Variant) -> Act:
    policy = load_policy(weights, load_vehicle().limits, variant)

    def act(batch: NavBatch, obs: ObsArray) -> FloatArray:
        return policy.twist(obs)
    return act


def ranges_from_observations(obs: ObsArray, range_max_m: float) -> FloatArray:
    """The scan inside observations (N, OBS_DIM) back in metres, NaN without a return (1.0)."""
    scaled = np.asarray(obs[:, :BEAM_COUNT], dtype=np.float64)
    return np.asarray(np.where(scaled >= 1.0, np.nan, scaled * range_max_m))


def follower_act() -> Act | None:
    """The route follower with stop-on-obstacle, if learning/follower_controller.py exists (it is built
    alongside; imported by name so that this table runs without it)."""
    try:
        module = importlib.import_module("learning.follower_controller")
    except ImportError:
        return None
    follower = module.FollowerController()

    def act(batch: NavBatch, obs: ObsArray) -> FloatArray:
        if hasattr(follower, "route_twist") and hasattr(follower, "stop_layer"):
            ranges = ranges_from_observations(obs, batch.vehicle.scanner.range_max_m)
            return np.asarray(follower.stop_layer(batch, follower.route_twist(batch), ranges))
        return np.asarray(follower(batch))
    return act


def zero_residual(obs: ObsArray) -> FloatArray:
    """The residual policy that corrects nothing: the hybrid's base and guard alone."""
    return np.zeros((len(obs), 3))


def hybrid_act(policy: Callable[[ObsArray], FloatArray] = zero_residual) -> Act:
    """The hybrid onboard navigation (`HybridController`, guard on) on the observation's scan."""
    module = importlib.import_module("learning.follower_controller")
    controller = module.HybridController(policy)

    def act(batch: NavBatch, obs: ObsArray) -> FloatArray:
        return np.asarray(controller.act(batch, ranges_from_observations(obs, batch.vehicle.scanner.range_max_m)))
    return act


def default_methods(models_dir: Path = MODELS_DIR) -> list[Method]:
    follower = importlib.util.find_spec("learning.follower_controller") is not None
    return [
        Method("SAC holonomic", "holonomic", lambda: policy_act(models_dir / "nav_sac_holonomic.pt", "holonomic")),
        Method("SAC differential", "differential",
               lambda: policy_act(models_dir / "nav_sac_differential.pt", "differential"), paper="SAC"),
        Method("DWA", "holonomic", lambda: DwaController().act, paper="DWA"),
        Method("route follower", "holonomic", _follower_or_raise if follower else None,
               pending="" if follower else "learning/follower_controller.py not present"),
        Method("hybrid onboard", "holonomic",
               (lambda: hybrid_act(shipped_residual(models_dir))) if follower else None,
               pending="" if follower else "learning/follower_controller.py not present"),
        Method("follower + guard", "holonomic", hybrid_act if follower else None,
               pending="" if follower else "learning/follower_controller.py not present"),
    ]


def shipped_residual(models_dir: Path = MODELS_DIR) -> Callable[[ObsArray], FloatArray]:
    """The residual the onboard node loads (unit actions of its mean)."""
    return load_policy(models_dir / "nav_sac_residual.pt", load_vehicle().limits, "residual").action


def select_methods(methods: Sequence[Method], keys: Sequence[str]) -> list[Method]:
    """The methods named by `keys` (METHOD_KEYS' short names or the row names), in the table's order."""
    wanted = set()
    for key in keys:
        name = METHOD_KEYS.get(key.strip().lower(), key.strip())
        if name not in METHOD_ORDER:
            raise ValueError(f"unknown method {key!r}: one of {', '.join(METHOD_KEYS)}")
        wanted.add(name)
    return [m for m in methods if m.name in wanted]


def _follower_or_raise() -> Act:
    act = follower_act()
    if act is None:
        raise RuntimeError("learning.follower_controller is present but does not import")
    return act


# -- running ------------------------------------------------------------------------------------------------

def episode_starts(batch: NavBatch) -> FloatArray:
    """What makes each environment's episode (N, k), yaw left out (the variants draw it differently)."""
    idx = np.arange(batch.n)
    parts = [batch.route.astype(np.float64), batch.route_len[:, None].astype(np.float64), batch.pose[:, 0:2],
             batch.noise_m[:, None], batch.ped_pos.reshape(batch.n, -1), batch.ped_speed,
             batch.ped_active.astype(np.float64), batch.peer_pos.reshape(batch.n, -1), batch.peer_speed,
             batch.peer_active.astype(np.float64), batch.goal_xy()[idx]]
    return np.concatenate(parts, axis=1)


def digest(starts: FloatArray) -> str:
    return hashlib.sha256(np.round(starts, 9).tobytes()).hexdigest()[:12]


def run_episodes(act: Act, config: NavEnvConfig, episodes: int, seed: int = EVAL_SEED,
                 progress: Callable[[int], None] | None = None) -> tuple[EvalRow, list[EpisodeMetrics], FloatArray]:
    """The first episode of each of `episodes` environments stepped together; returns the row, the
    episodes and their starts (`episode_starts`). `progress(k)` is told of k more episodes done."""
    batch = NavBatch(config, episodes, seed)
    obs = batch.reset_all()
    starts = episode_starts(batch)
    done: dict[int, EpisodeMetrics] = {}
    while len(done) < episodes:
        res = batch.step_twist(act(batch, obs))
        new = [i for i in res.episodes if i not in done]
        for i in new:
            done[i] = res.episodes[i]
        if progress is not None and new:
            progress(len(new))
        obs = res.obs
    ms = [done[i] for i in range(episodes)]
    return summarise(config.layout, ms), ms, starts


def run_table(methods: Sequence[Method], layouts: Sequence[str] = EVAL_LAYOUTS, episodes: int = 100,
              seed: int = EVAL_SEED, show_progress: bool = True, max_steps: int | None = None) -> list[MethodRow]:
    """Rows by layout, then method in the given order. Raises if two methods of a layout got different
    episodes. `max_steps` shortens the episodes (the seed's 500 otherwise; a quick check's knob)."""
    rows: list[MethodRow] = []
    for layout in layouts:
        seen: dict[str, str] = {}
        for m in methods:
            if m.make is None:
                rows.append(MethodRow(m.name, layout, None, note=m.pending))
                continue
            act = m.make()
            bar = tqdm(total=episodes, desc=f"{layout} {m.name}", unit="ep", disable=not show_progress,
                       mininterval=1.0, leave=False)
            t0 = time.perf_counter()
            config = evaluation_config(layout, m.variant)
            if max_steps is not None:
                config = replace(config, max_steps=max_steps)
            row, _, starts = run_episodes(act, config, episodes, seed, bar.update)
            bar.close()
            d = digest(starts)
            seen[m.name] = d
            rows.append(MethodRow(m.name, layout, row, d, time.perf_counter() - t0))
            if show_progress:
                print(f"  {layout} {m.name}: success {row.success_pct:.0f} %, collision {row.collision_pct:.0f} %, "
                      f"timeout {row.timeout_pct:.0f} % ({time.perf_counter() - t0:.0f} s)", flush=True)
        if len(set(seen.values())) > 1:
            raise RuntimeError(f"layout {layout}: the methods ran different episodes: {seen}")
    return rows


# -- formatting ---------------------------------------------------------------------------------------------

def _fmt(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2f}"


def format_table(rows: Sequence[MethodRow], methods: Sequence[Method]) -> str:
    paper_of = {m.name: m.paper for m in methods}
    lines = ["| layout | method | episodes | success % | collision % | timeout % | mean return | path m (successes) "
             "| energy | smoothness |", "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        if r.row is None:
            lines.append(f"| {r.layout} | {r.method} | pending | - | - | - | - | - | - | - |")
        else:
            e = r.row
            lines.append(f"| {r.layout} | {r.method} | {e.episodes} | {e.success_pct:.1f} | {e.collision_pct:.1f} | "
                         f"{e.timeout_pct:.1f} | {e.mean_return:.2f} | {_fmt(e.path_length_m)} | {e.energy:.2f} | "
                         f"{e.smoothness:.2f} |")
        key = paper_of.get(r.method)
        if key is not None and (key, r.layout) in PAPER_TABLE3:
            s, c, t, rew, path, en, sm = PAPER_TABLE3[(key, r.layout)]
            lines.append(f"| {r.layout} | *{PAPER_LABEL[key]}* | 100 | {s:.1f} | {c:.1f} | {t:.1f} | {rew:.2f} | "
                         f"{path:.2f} | {en:.2f} | {sm:.2f} |")
    return "\n".join(lines)


def format_averages(rows: Sequence[MethodRow]) -> str:
    """Seed 002's Table 4: per-method means over the layouts run."""
    lines = ["| method | layouts | success % | collision % | timeout % | path m | energy | smoothness |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name in dict.fromkeys(r.method for r in rows):
        done = [r.row for r in rows if r.method == name and r.row is not None]
        if not done:
            lines.append(f"| {name} | pending | - | - | - | - | - | - |")
            continue
        paths = [e.path_length_m for e in done if not math.isnan(e.path_length_m)]
        path = float(np.mean(paths)) if paths else math.nan
        lines.append(f"| {name} | {len(done)} | {np.mean([e.success_pct for e in done]):.1f} | "
                     f"{np.mean([e.collision_pct for e in done]):.2f} | {np.mean([e.timeout_pct for e in done]):.1f} | "
                     f"{_fmt(path)} | {np.mean([e.energy for e in done]):.2f} | "
                     f"{np.mean([e.smoothness for e in done]):.2f} |")
    lines.append("| *seed 002 SAC (paper)* | 4 | 76.0 | 1.50 | 22.5 | 15.54 | 13.81 | 25.16 |")
    lines.append("| *seed 002 DWA (paper)* | 4 | 0.0 | 9.25 | 90.8 | 29.63 | 7.81 | 15.68 |")
    return "\n".join(lines)


# -- latency ------------------------------------------------------------------------------------------------

@dataclass
class Latency:
    calls: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    mean_ms: float


def policy_latency(weights: Path = MODELS_DIR / "nav_sac_holonomic.pt", calls: int = 10_000, warmup: int = 200,
                   seed: int = EVAL_SEED) -> Latency:
    """One observation per call, as the onboard node runs it: torch on one thread, inference mode (inside
    `NavPolicy.action`), the twist out. Observations from an evaluation batch of Layout A."""
    torch.set_num_threads(1)
    policy = load_policy(weights, load_vehicle().limits, "holonomic")
    obs = NavBatch(evaluation_config("A", "holonomic"), 64, seed).reset_all()
    for i in range(warmup):
        policy.twist(obs[i % len(obs)])
    t = np.empty(calls)
    for i in range(calls):
        o = obs[i % len(obs)]
        t0 = time.perf_counter_ns()
        policy.twist(o)
        t[i] = (time.perf_counter_ns() - t0) / 1e6
    return Latency(calls, float(np.percentile(t, 50)), float(np.percentile(t, 99)), float(t.max()), float(t.mean()))


def format_latency(lat: Latency) -> str:
    return (f"Inference latency of the holonomic policy ({lat.calls} calls, one observation each, torch on one "
            f"thread, inference mode): p50 {lat.p50_ms:.3f} ms, p99 {lat.p99_ms:.3f} ms, max {lat.max_ms:.3f} ms "
            f"(mean {lat.mean_ms:.3f} ms). Seed 002: 8.7 ms mean, 12.4 ms p99 on a laptop CPU; the issue's goal: "
            "p99 under 1 ms.")


def format_latency_section(lat: Latency, command: str, load: tuple[float, float, float] | None = None) -> str:
    """BENCHMARKS.md's latency section (`agv eval nav --latency-only`): the command, the numbers, and the
    machine's load averages when it ran (1, 5, 15 min; a quiet machine is what the numbers are for)."""
    where = "" if load is None else (f" Load averages when it ran (1 / 5 / 15 min): {load[0]:.2f} / {load[1]:.2f} / "
                                     f"{load[2]:.2f} on {os.cpu_count()} cores.")
    return f"Command: `.venv/bin/{command}`.\n\n{format_latency(lat)}{where}"


def format_section(rows: Sequence[MethodRow], methods: Sequence[Method], latency: Latency | None, command: str,
                   wall_s: float, seed: int = EVAL_SEED) -> str:
    """The BENCHMARKS.md section: command, protocol, Table 3, Table 4's averages, latency (None: a pointer to
    its own section, `LATENCY_SECTION`), what is pending."""
    pending = [f"{m.name}: pending ({m.pending})" for m in methods if m.make is None]
    digests = sorted({f"{r.layout} {r.starts_digest}" for r in rows if r.starts_digest})
    episodes = next((r.row.episodes for r in rows if r.row is not None), 0)
    lines = [
        f"Command: `.venv/bin/{command}` (wall time {wall_s:.0f} s on the shared 2-core machine, one torch thread).",
        "",
        f"Fast environment (`learning/nav_env.py`), {episodes} episodes per layout and method at the seed's maximum "
        "density (5 pedestrians, 3 peer AGVs, scanner noise 0.02 m), episodes from seed "
        f"{seed}, paired: every method runs the same episodes (fingerprints of their starts: "
        f"{', '.join(digests)}). Episodes are 1-3 route hops toward the next route node (as the hybrid hands "
        "goals over), not the seed's routes to its five goal points: path, energy and smoothness are ours "
        "(energy: sum of |v|^2 + w^2 of the command; smoothness: sum of |dvx| + |dvy| + |dw|; path: mean over "
        "successes) and not comparable one to one. SAC: the shipped weights (under-trained, see their cards), "
        "mean action. DWA: `learning/dwa.py` on the scan (decision in docs/decisions.md), holonomic; the "
        "seed's DWA ran ROS parameters on the ground-truth map. Route follower: "
        "`learning/follower_controller.py` (route law + stop-on-obstacle), holonomic. Hybrid onboard: "
        "`HybridController` as the onboard node runs it (route follower, the shipped residual "
        "`models/nav_sac_residual.pt` trained with the guard in its loop, decision 68; predictive guard: scan "
        "tracking with constant-velocity prediction, time-to-collision slow / stop / sidestep, the warning field, "
        "a progress watchdog; the stop layer on top), holonomic (decision 64). Follower + guard: the same with "
        "the residual held at zero. Environment: "
        f"`{ENV_VERSION}` (pedestrians react to the vehicles as the plant's crowd does, decision 64: to the "
        "vehicle under test where it will be, to the patrolling peers where they are, decision 72).",
        "",
        format_table(rows, methods),
        "",
        "Means over the layouts (seed 002's Table 4):",
        "",
        format_averages(rows),
        "",
        (format_latency(latency) + " Measured on the shared machine under load (other engineers' training and "
         "tests running): the tail is the machine's, not the network's.") if latency is not None else
        (f"Inference latency: section \"{LATENCY_SECTION[1]}\" (`agv eval nav --latency-only --write`, measured "
         "on its own, on a quiet machine)."),
    ]
    if pending:
        lines += ["", "Not measured: " + "; ".join(pending) + "."]
    return "\n".join(lines)


# -- what the collisions are --------------------------------------------------------------------------------

CONTACT_KINDS = ("static", "pedestrian into standing AGV", "pedestrian closing faster", "AGV closing faster",
                 "peer AGV, vehicle standing", "peer AGV closing faster", "AGV closing faster on a peer")
STANDING_M_S = 0.05  # below this planar speed the vehicle counts as standing
# A person's own walking pulls at most its capped speed over the 0.5 s relaxation (1.6 / 0.5 m/s^2): a peer AGV's
# repulsion toward the vehicle above that is more than the person could walk in with, a person pushed in
PEER_PUSH_M_S2 = 3.2
PUSHED_BY_PEER = "of which the person pushed in by a peer AGV"  # a count beside CONTACT_KINDS in the census


class _CensusBatch(NavBatch):
    """A `NavBatch` that classifies each contact just before the episode is reset (`contacts`)."""

    def __init__(self, config: NavEnvConfig, n: int, seed: int) -> None:
        super().__init__(config, n, seed)
        self.contacts: list[dict[str, float | str]] = []

    def _reset_one(self, i: int) -> None:
        if self.steps[i] > 0 and self.collisions()[i]:
            self.contacts.append(self.classify_contact(i))
        super()._reset_one(i)

    def classify_contact(self, i: int) -> dict[str, float | str]:
        """Who touched whom in environment i: static geometry, a pedestrian (who closed faster along the
        line between them), a peer AGV. Speeds are world-frame, m/s; for a person, `peer_push_m_s2` is the peer
        AGVs' repulsion on them toward the vehicle (the crowd's social force, nav_env `peer_repulsion`)."""
        xy, yaw = self.pose[i, 0:2], self.pose[i, 2]
        c, s = math.cos(yaw), math.sin(yaw)
        v_world = np.array([c * self.vel[i, 0] - s * self.vel[i, 1], s * self.vel[i, 0] + c * self.vel[i, 1]])
        speed = float(np.hypot(*v_world))
        standing = speed < STANDING_M_S
        dist, normal = point_box_distance_m(self.ped_pos[i], xy[None], self.half_m, np.array([yaw]))
        touching = (dist < self.config.pedestrian_radius_m) & self.ped_active[i]
        if touching.any():
            k = int(np.flatnonzero(touching)[np.argmin(dist[touching])])
            n_out = normal[k]  # from the vehicle toward the person
            ped_in = float(-(self.ped_vel[i, k] @ n_out))  # the person's speed toward the vehicle
            agv_in = float(v_world @ n_out)  # the vehicle's speed toward the person
            kind = ("pedestrian into standing AGV" if standing else
                    "pedestrian closing faster" if ped_in >= agv_in else "AGV closing faster")
            push = self.peer_repulsion()[i, k]
            return {"kind": kind, "agv_speed_m_s": speed, "other_in_m_s": ped_in, "agv_in_m_s": agv_in,
                    "peer_push_m_s2": float(-(push @ n_out))}
        peers = boxes_overlap(xy[None], self.half_m, np.array([yaw]), self.peer_pos[i], self.half_m,
                              self.peer_yaw[i]) & self.peer_active[i]
        if peers.any():
            k = int(np.flatnonzero(peers)[0])
            line = self.peer_pos[i, k] - xy
            line = line / max(float(np.hypot(*line)), 1e-9)  # from the vehicle toward the peer
            peer_in = float(-(self.peer_velocity()[i, k] @ line))
            agv_in = float(v_world @ line)
            kind = ("peer AGV, vehicle standing" if standing else
                    "peer AGV closing faster" if peer_in >= agv_in else "AGV closing faster on a peer")
            return {"kind": kind, "agv_speed_m_s": speed, "other_in_m_s": peer_in, "agv_in_m_s": agv_in}
        return {"kind": "static", "agv_speed_m_s": speed, "other_in_m_s": 0.0, "agv_in_m_s": 0.0}


def collision_census(act: Act, layout: str = "A", collisions: int = 100, envs: int = 100, seed: int = EVAL_SEED,
                     max_steps: int = 20_000) -> dict[str, int]:
    """Counts of `CONTACT_KINDS` over the first `collisions` contacts of a controller on a layout at the
    seed's maximum density (episodes run on, reset after each end, until that many contacts), and under
    `PUSHED_BY_PEER` how many of the people's contacts had a peer AGV pushing the person toward the vehicle
    harder than the person walks (`PEER_PUSH_M_S2`)."""
    batch = _CensusBatch(evaluation_config(layout, "holonomic"), envs, seed)
    obs = batch.reset_all()
    for _ in range(max_steps):
        if len(batch.contacts) >= collisions:
            break
        obs = batch.step_twist(act(batch, obs)).obs
    counts = dict.fromkeys((*CONTACT_KINDS, PUSHED_BY_PEER), 0)
    for contact in batch.contacts[:collisions]:
        counts[str(contact["kind"])] += 1
        counts[PUSHED_BY_PEER] += float(contact.get("peer_push_m_s2", 0.0)) > PEER_PUSH_M_S2
    return counts


def census_methods(models_dir: Path = MODELS_DIR) -> dict[str, Callable[[], Act]]:
    """Controllers `collision_census` can be run on: the follower, the hybrid as evaluated (guard, zero
    residual), with the shipped residual, and the hybrid as it was before the guard (residual, no guard)."""
    def residual() -> Callable[[ObsArray], FloatArray]:
        return shipped_residual(models_dir)

    def unguarded() -> Act:
        module = importlib.import_module("learning.follower_controller")
        controller = module.HybridController(residual(), guard=None)
        return lambda batch, obs: np.asarray(controller.act(batch, ranges_from_observations(
            obs, batch.vehicle.scanner.range_max_m)))
    return {"follower": _follower_or_raise, "hybrid": hybrid_act, "hybrid-residual": lambda: hybrid_act(residual()),
            "hybrid-unguarded": unguarded}


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description="what a controller's collisions are (decision 64)")
    parser.add_argument("method", choices=sorted(census_methods()))
    parser.add_argument("--layout", default="A")
    parser.add_argument("--collisions", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(json.dumps(collision_census(census_methods()[args.method](), args.layout, args.collisions)))
