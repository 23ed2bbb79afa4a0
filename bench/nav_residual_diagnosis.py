"""What a trained residual does to the hybrid (issue 5, decision 76): Table 3's hybrid episodes run twice, with
the residual's mean action and with the residual held at zero (follower + guard), side by side.

    .venv/bin/python bench/nav_residual_diagnosis.py [--weights models/nav_sac_residual.pt] [--layouts A,B,C,D]
        [--episodes 100] [--seed 20261215] [--write]

Both runs step `learning.follower_controller.ResidualBatch` on Table 3's episodes (seed EVAL_SEED, the seed's
maximum density; `--seed` draws others), which is `agv eval nav`'s hybrid row step for step
(tests/learning/test_train_nav.py). Per layout and run: success / collision / timeout %, the residual's mean
size per step (|a| summed over its three unit axes), the steps per episode the stop layer holds the vehicle,
and the mean length of the successes.
Then the episodes the residual loses (a timeout where the zero residual succeeds): the share of their steps
held, and while held the median distance to the nearest person (centre to centre) and to the nearest scan
return behind the vehicle (beams more than 150 degrees off its heading).

--write replaces the "nav-residual-diagnosis" section of BENCHMARKS.md (with --seed, a section of that seed's).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from learning.follower_controller import ResidualBatch
from learning.nav_env import EpisodeMetrics, evaluation_config
from learning.train_nav import EVAL_SEED, PolicyFn, zero_residual
from onboard.nav_policy import load_policy
from tools.benchmarks_md import write_section

FloatArray = npt.NDArray[np.float64]
BEHIND_RAD = np.radians(150.0)


@dataclass
class Episodes:
    metrics: list[EpisodeMetrics]
    residual_sum: FloatArray  # per episode: sum over its steps of |a| (three unit axes)
    held_steps: FloatArray  # per episode: steps the stop layer held the vehicle
    held_person_m: list[list[float]] = field(default_factory=list)  # per episode, per held step
    held_behind_m: list[list[float]] = field(default_factory=list)


def run(policy: PolicyFn, layout: str, episodes: int, seed: int = EVAL_SEED) -> Episodes:
    batch = ResidualBatch(evaluation_config(layout, "residual"), episodes, seed)
    obs = batch.reset_all()
    behind = np.abs(batch.beam_angles) > BEHIND_RAD
    done: dict[int, EpisodeMetrics] = {}
    out = Episodes([], np.zeros(episodes), np.zeros(episodes), [[] for _ in range(episodes)],
                   [[] for _ in range(episodes)])
    while len(done) < episodes:
        live = np.array([i not in done for i in range(episodes)])
        action = np.asarray(policy(obs), dtype=np.float64)
        twist = batch.hybrid_twist(action)
        held = live & batch.follower.stopped
        out.residual_sum += np.where(live, np.abs(action).sum(-1), 0.0)
        out.held_steps += held
        person = np.hypot(*(batch.ped_pos - batch.pose[:, None, 0:2]).transpose(2, 0, 1)).min(-1)
        ranges = np.where(np.isfinite(batch.last_ranges_m), batch.last_ranges_m, np.inf)[:, behind].min(-1)
        for i in np.flatnonzero(held):
            out.held_person_m[i].append(float(person[i]))
            out.held_behind_m[i].append(float(ranges[i]))
        res = batch.step_twist(twist)
        batch._keep_scan(res.obs)  # as ResidualBatch.step: the scan the next action sees
        for i, m in res.episodes.items():
            done.setdefault(i, m)
        obs = res.obs
    out.metrics = [done[i] for i in range(episodes)]
    return out


def _pct(eps: Episodes, outcome: str) -> float:
    return 100.0 * sum(m.outcome == outcome for m in eps.metrics) / len(eps.metrics)


def _row(layout: str, name: str, eps: Episodes) -> str:
    steps = np.array([m.steps for m in eps.metrics], dtype=float)
    ok = [m.steps for m in eps.metrics if m.outcome == "success"]
    return (f"| {layout} | {name} | {_pct(eps, 'success'):.0f} / {_pct(eps, 'collision'):.0f} / "
            f"{_pct(eps, 'timeout'):.0f} | {float(np.sum(eps.residual_sum) / np.sum(steps)):.2f} | "
            f"{float(np.mean(eps.held_steps)):.1f} | {float(np.mean(ok)) if ok else float('nan'):.1f} |")


def _lost_line(layout: str, trained: Episodes, zero: Episodes) -> str:
    lost = [i for i, (a, b) in enumerate(zip(trained.metrics, zero.metrics, strict=True))
            if a.outcome == "timeout" and b.outcome == "success"]
    if not lost:
        return f"- {layout}: the residual loses no episode the zero residual wins."
    held = [trained.held_steps[i] / trained.metrics[i].steps for i in lost]
    person = [d for i in lost for d in trained.held_person_m[i]]
    behind = [d for i in lost for d in trained.held_behind_m[i] if np.isfinite(d)]
    return (f"- {layout}: {len(lost)} episode{'s' if len(lost) > 1 else ''} lost to the residual (timeouts where "
            "the zero residual succeeds); "
            f"held {100 * float(np.mean(held)):.0f} % of their steps; while held, the nearest person at median "
            f"{float(np.median(person)):.2f} m, the nearest return behind at median "
            f"{float(np.median(behind)) if behind else float('nan'):.2f} m.")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", type=Path, default=Path("models/nav_sac_residual.pt"))
    parser.add_argument("--layouts", default="A,B,C,D")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="episode seed (default Table 3's)")
    parser.add_argument("--write", action="store_true", help="replace the BENCHMARKS.md section")
    args = parser.parse_args()
    torch.set_num_threads(1)
    layouts = [s.strip().upper() for s in args.layouts.split(",") if s.strip()]
    probe = ResidualBatch(evaluation_config(layouts[0], "residual"), 1)
    policy = load_policy(args.weights, probe.vehicle.limits, "residual")
    t0 = time.perf_counter()
    rows, lost = [], []
    for layout in layouts:
        trained = run(policy.action, layout, args.episodes, args.seed)
        zero = run(zero_residual, layout, args.episodes, args.seed)
        rows += [_row(layout, "trained residual", trained), _row(layout, "residual at zero", zero)]
        lost.append(_lost_line(layout, trained, zero))
        print(rows[-2], rows[-1], lost[-1], sep="\n", flush=True)
    command = (f"`.venv/bin/python bench/nav_residual_diagnosis.py --weights {args.weights.as_posix()} "
               f"--layouts {','.join(layouts)} --episodes {args.episodes} --seed {args.seed}"
               f"{' --write' if args.write else ''}`")
    body = "\n".join([
        f"Command: {command} ({time.perf_counter() - t0:.0f} s). The hybrid's episodes from seed {args.seed} "
        f"(Table 3's: {EVAL_SEED}; 5 "
        "pedestrians, 3 peer AGVs) with the residual's mean action and with the residual at zero "
        "(`ResidualBatch`, `agv eval nav`'s hybrid row step for step). |a|: the residual's size per step, summed "
        "over its three unit axes; held: steps per episode the stop layer holds the vehicle; steps: the mean "
        "length of the successes.", "",
        "| layout | residual | success / collision / timeout % | mean abs(a) per step | held steps per episode "
        "| steps (successes) |", "| --- | --- | --- | ---: | ---: | ---: |", *rows, "", *lost, ""])
    if args.write:
        name, heading = "nav-residual-diagnosis", "Navigation: what the trained residual does"
        if args.seed != EVAL_SEED:  # other episodes than Table 3's: a section of their own
            name, heading = f"{name}-seed{args.seed}", f"{heading}, episodes from seed {args.seed}"
        print(f"updated {write_section(name, heading, body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
