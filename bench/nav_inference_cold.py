"""Navigation-policy inference warm and cold: why a 10 Hz decision in a real-time process costs far more
than the same call in a tight loop (docs/realtime.md, Known limits).

    .venv/bin/python bench/nav_inference_cold.py [--weights nav_sac_residual] [--calls 150] [--write]

One NavNode (onboard/nav_node.py) with the shipped weights, one torch thread, inference mode. For the
eager actor and for a TorchScript trace of it (trace + freeze, same outputs), side by side:
- warm: calls back to back;
- after idle: a 20 ms sleep before each call (the 100 ms between decisions, shortened);
- after eviction: 32 MB of numpy traffic before each call (what the other groups and the plant do to
  the caches).
Also the observation build. Prints p50 / p99 in us; --write puts the table in BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

import numpy as np
import torch

from hil.scenario import MODELS_DIR
from interfaces.vehicle import DEFAULT_VEHICLE_FILE, load_vehicle
from onboard.nav_node import NavigationConfig, NavNode
from tools.benchmarks_md import write_section

IDLE_S = 0.02
EVICT_FLOATS = 4_000_000  # 32 MB, several times the last-level cache


class _Deterministic(torch.nn.Module):
    """The actor's mean action (tanh of the mean), as one module to trace."""

    def __init__(self, actor: torch.nn.Module) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.actor(obs)[0])


def _time_us(call: Callable[[], object], calls: int, before: Callable[[], None] | None) -> tuple[float, float]:
    samples = []
    for _ in range(calls):
        if before is not None:
            before()
        t0 = time.perf_counter_ns()
        call()
        samples.append(time.perf_counter_ns() - t0)
    a = np.array(samples[10:]) / 1e3  # the first calls load code and allocate
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="nav_sac_residual", help="a weights name in models/")
    parser.add_argument("--calls", type=int, default=150, help="calls per row")
    parser.add_argument("--write", action="store_true", help="replace BENCHMARKS.md's section with this table")
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = load_vehicle(DEFAULT_VEHICLE_FILE)
    node = NavNode(NavigationConfig(mode="policy", weights=MODELS_DIR / f"{args.weights}.pt"), spec)
    beams = len(spec.scanner.beam_angles_rad())

    def observe() -> np.ndarray:
        return node.observation([3.0] * beams, (1.0, 2.0, 0.3), (0.5, 0.0, 0.1), (3.0, 2.0), (0.5, 0.0, 0.0))

    obs_np = observe()
    obs = torch.as_tensor(obs_np)
    actor = node.policy.actor.eval()
    with torch.inference_mode():
        traced = torch.jit.freeze(torch.jit.trace(_Deterministic(actor).eval(), obs))
        if not torch.equal(traced(obs), actor.deterministic(obs)):
            raise AssertionError("the trace does not give the eager actor's action")
    big = np.random.default_rng(0).random(EVICT_FLOATS)

    def idle() -> None:
        time.sleep(IDLE_S)

    def evict() -> None:
        float((big * 2.0).sum())

    rows: list[tuple[str, Callable[[], object]]] = [
        ("observation", observe),
        ("forward, eager", lambda: actor.deterministic(torch.as_tensor(obs_np)).numpy()),
        ("forward, trace + freeze", lambda: traced(torch.as_tensor(obs_np)).numpy()),
    ]
    lines = [f"Command: `.venv/bin/python {' '.join(['bench/nav_inference_cold.py', *sys.argv[1:]])}`  ",
             f"Weights {args.weights}, {args.calls} calls per row, torch {torch.__version__}, one thread; load "
             f"average {os.getloadavg()[0]:.1f}. Idle: {IDLE_S * 1e3:g} ms sleep before each call; evicted: "
             f"{EVICT_FLOATS * 8 // 1_000_000} MB of numpy traffic before each call. Microseconds.", "",
             "| call | warm p50 | warm p99 | after idle p50 | after idle p99 | evicted p50 | evicted p99 |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    with torch.inference_mode():
        for name, call in rows:
            warm = _time_us(call, args.calls, None)
            after_idle = _time_us(call, args.calls, idle)
            evicted = _time_us(call, args.calls, evict)
            lines.append(f"| {name} | {warm[0]:.0f} | {warm[1]:.0f} | {after_idle[0]:.0f} | {after_idle[1]:.0f} | "
                         f"{evicted[0]:.0f} | {evicted[1]:.0f} |")
    body = "\n".join(lines)
    print(body)
    if args.write:
        print(f"updated {write_section('nav-inference-cold', 'Navigation inference, warm and cold', body)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
