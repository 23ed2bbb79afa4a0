"""The scenario table of `agv eval dispatch`: seed 000's Tables 6 and 7 (mean tardiness and unloaded-travel
energy per task, mean and std over the instances of each (q, lambda)) for every strategy, next to the paper's."""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from scipy import stats

from fleet_manager.dispatch.des import Simulator, instance
from fleet_manager.dispatch.id3qn import DEFAULT_WEIGHTS, Id3qnStrategy
from fleet_manager.dispatch.shop_floor import PAPER_SHOP_FLOOR, SCENARIOS, ShopFloor
from fleet_manager.dispatch.strategies import STRATEGIES, DispatchStrategy

# Seed 000, Tables 6 and 7: (mean, std) of tardiness and unloaded-travel energy, MIWT and ID3QN.
PAPER_TARDINESS: dict[tuple[int, float], dict[str, tuple[float, float]]] = {
    (3, 80.0): {"miwt": (5770.26, 888.08), "id3qn": (14.88, 6.13)},
    (3, 100.0): {"miwt": (1151.66, 404.83), "id3qn": (6.75, 0.83)},
    (3, 120.0): {"miwt": (172.21, 97.51), "id3qn": (4.10, 0.72)},
    (4, 80.0): {"miwt": (471.76, 366.37), "id3qn": (9.87, 1.93)},
    (4, 100.0): {"miwt": (46.96, 19.60), "id3qn": (5.81, 1.40)},
    (4, 120.0): {"miwt": (15.70, 7.08), "id3qn": (3.03, 0.48)},
    (5, 80.0): {"miwt": (45.39, 39.25), "id3qn": (6.67, 0.87)},
    (5, 100.0): {"miwt": (7.14, 2.24), "id3qn": (4.56, 0.84)},
    (5, 120.0): {"miwt": (2.50, 0.90), "id3qn": (2.39, 0.18)},
}
PAPER_ENERGY: dict[tuple[int, float], dict[str, tuple[float, float]]] = {
    (3, 80.0): {"miwt": (594.11, 14.19), "id3qn": (477.63, 3.24)},
    (3, 100.0): {"miwt": (599.49, 11.14), "id3qn": (486.82, 13.78)},
    (3, 120.0): {"miwt": (596.29, 8.19), "id3qn": (492.19, 11.74)},
    (4, 80.0): {"miwt": (592.97, 13.43), "id3qn": (494.67, 5.04)},
    (4, 100.0): {"miwt": (598.83, 10.86), "id3qn": (487.76, 12.67)},
    (4, 120.0): {"miwt": (595.99, 8.79), "id3qn": (495.00, 9.91)},
    (5, 80.0): {"miwt": (592.74, 12.74), "id3qn": (486.56, 12.68)},
    (5, 100.0): {"miwt": (598.87, 11.25), "id3qn": (487.37, 12.27)},
    (5, 120.0): {"miwt": (596.07, 8.34), "id3qn": (493.52, 11.26)},
}
COLUMNS = ("nearest", "miwt", "batch", "id3qn")
LABELS = {"nearest": "nearest idle", "miwt": "MIWT", "batch": "batch (LSA)", "id3qn": "ID3QN"}


@dataclass(frozen=True, slots=True)
class InstanceResult:
    q: int
    lambda_s: float
    index: int
    strategy: str
    mean_tardiness_s: float
    mean_unloaded_as: float
    swaps: int
    forced_swaps: int
    min_soc: float


@cache
def _id3qn(weights: Path) -> Id3qnStrategy:
    """One loaded network per process and weights file (inference only: the strategy keeps no state)."""
    return Id3qnStrategy(weights)


def run_instance(q: int, lambda_s: float, index: int, n_tasks: int, shop: ShopFloor = PAPER_SHOP_FLOOR,
                 id3qn_weights: Path | None = DEFAULT_WEIGHTS) -> list[InstanceResult]:
    """Every registered strategy, and ID3QN with the given weights (None: left out), on one instance (the same
    tasks and initial SoC for each)."""
    tasks, soc = instance(shop, q, lambda_s, index, n_tasks)
    strategies: dict[str, DispatchStrategy] = {name: cls() for name, cls in STRATEGIES.items()}
    if id3qn_weights is not None:
        strategies["id3qn"] = _id3qn(id3qn_weights)
    out = []
    for name, strategy in strategies.items():
        r = Simulator(shop, tasks, soc).run(strategy)
        out.append(InstanceResult(q, lambda_s, index, name, r.mean_tardiness_s, r.mean_unloaded_as, r.swaps,
                                  r.forced_swaps, r.min_charge_as / shop.battery_capacity_as))
    return out


def _run_unit(unit: tuple[int, float, int, int, Path | None]) -> list[InstanceResult]:
    q, lam, index, n_tasks, weights = unit
    return run_instance(q, lam, index, n_tasks, id3qn_weights=weights)


def run_table(instances: int, n_tasks: int, jobs: int = 1, progress: Callable[[int, int], None] | None = None,
              id3qn_weights: Path | None = DEFAULT_WEIGHTS) -> list[InstanceResult]:
    if id3qn_weights is not None:
        _id3qn(id3qn_weights)  # a missing or broken weights file fails here, before any work
    units = [(q, lam, i, n_tasks, id3qn_weights) for q, lam in SCENARIOS for i in range(instances)]
    results: list[InstanceResult] = []
    done = 0
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            chunks: Iterable[list[InstanceResult]] = pool.map(_run_unit, units, chunksize=max(1, len(units) // 32))
            for chunk in chunks:
                results.extend(chunk)
                done += 1
                if progress:
                    progress(done, len(units))
    else:
        for unit in units:
            results.extend(_run_unit(unit))
            done += 1
            if progress:
                progress(done, len(units))
    return results


def _mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample std over the instances (the paper does not say which std; n - 1 here)."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def summarize(results: list[InstanceResult]) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for q, lam in SCENARIOS:
        per: dict[str, object] = {}
        for name in COLUMNS:
            mine = [r for r in results if (r.q, r.lambda_s, r.strategy) == (q, lam, name)]
            if not mine:
                continue
            tard = [r.mean_tardiness_s for r in mine]
            energy = [r.mean_unloaded_as for r in mine]
            per[name] = {"tardiness_s": _mean_std(tard), "unloaded_as": _mean_std(energy),
                         "instances": {"tardiness_s": tard, "unloaded_as": energy,
                                       "swaps": [r.swaps for r in mine], "forced_swaps": [r.forced_swaps for r in mine],
                                       "min_soc": [r.min_soc for r in mine]}}
        if per:
            rows.append({"q": q, "lambda_s": lam, "strategies": per,
                         "paper": {"tardiness_s": PAPER_TARDINESS[(q, lam)], "unloaded_as": PAPER_ENERGY[(q, lam)]}})
    return rows


def format_tables(rows: list[dict[str, object]]) -> str:
    """Two markdown tables in the shape of Tables 6 and 7, ours then the paper's MIWT and ID3QN."""
    out: list[str] = []
    for key, title in (("tardiness_s", "Mean tardiness per task, s (Table 6)"),
                       ("unloaded_as", "Unloaded-travel energy per task, A s (Table 7)")):
        out += [f"{title}:", "",
                "| (q, λ) | " + " | ".join(LABELS[c] for c in COLUMNS) + " | paper MIWT | paper ID3QN |",
                "| --- |" + " ---: |" * (len(COLUMNS) + 2)]
        for row in rows:
            per = row["strategies"]
            paper = row["paper"]
            assert isinstance(per, dict) and isinstance(paper, dict)
            cells = []
            for c in COLUMNS:
                if c in per:
                    mean, std = per[c][key]
                    cells.append(f"{mean:.2f} ± {std:.2f}")
                else:
                    cells.append("—")
            cells += [f"{m:.2f} ± {s:.2f}" for m, s in (paper[key]["miwt"], paper[key]["id3qn"])]
            out.append(f"| ({row['q']}, {row['lambda_s']:.0f}) | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out).rstrip()



TIE_RELATIVE = 0.02  # decision 51: within 2 % of the best overall mean tardiness counts as tied
TIE_CONFIDENCE = 0.95


@dataclass(frozen=True, slots=True)
class Verdict:
    """ID3QN against the best other strategy by mean tardiness over every instance of the table (decision 51)."""

    overall_s: dict[str, float]  # strategy -> mean tardiness over all instances
    best_other: str
    instances: int
    diff_mean_s: float  # ID3QN - best other, paired per instance
    diff_ci_s: tuple[float, float]  # paired t interval at TIE_CONFIDENCE
    scenarios_at_or_below_miwt: int
    scenarios: int

    @property
    def best(self) -> bool:
        return self.diff_mean_s <= 0.0

    @property
    def tied(self) -> bool:
        """Not better, but within TIE_RELATIVE of the best, or the paired interval holds 0 (not shown worse)."""
        return not self.best and (self.diff_mean_s <= TIE_RELATIVE * self.overall_s[self.best_other]
                                  or self.diff_ci_s[0] <= 0.0)

    @property
    def outcome(self) -> str:
        return "best" if self.best else "tied" if self.tied else "worse"


def verdict(results: list[InstanceResult]) -> Verdict | None:
    """None when ID3QN is not in the results."""
    by: dict[str, dict[tuple[int, float, int], float]] = {}
    for r in results:
        by.setdefault(r.strategy, {})[(r.q, r.lambda_s, r.index)] = r.mean_tardiness_s
    if "id3qn" not in by:
        return None
    keys = sorted(by["id3qn"])
    overall = {name: statistics.fmean(v[k] for k in keys) for name, v in by.items()}
    best_other = min((n for n in overall if n != "id3qn"), key=overall.__getitem__)
    diffs = [by["id3qn"][k] - by[best_other][k] for k in keys]
    mean = statistics.fmean(diffs)
    if len(diffs) > 1:
        half = float(stats.t.ppf(0.5 + TIE_CONFIDENCE / 2, len(diffs) - 1)) * statistics.stdev(diffs) \
            / math.sqrt(len(diffs))
    else:
        half = math.inf
    scen = sorted({(k[0], k[1]) for k in keys})
    below = 0
    if "miwt" in by:
        for q, lam in scen:
            ks = [k for k in keys if (k[0], k[1]) == (q, lam)]
            below += statistics.fmean(by["id3qn"][k] for k in ks) <= statistics.fmean(by["miwt"][k] for k in ks)
    return Verdict(overall, best_other, len(keys), mean, (mean - half, mean + half), below, len(scen))


def format_verdict(v: Verdict) -> str:
    overall = ", ".join(f"{LABELS.get(n, n)} {s:.2f}" for n, s in sorted(v.overall_s.items(), key=lambda x: x[1]))
    return (f"Mean tardiness over all {v.instances} instances (s): {overall}. ID3QN minus the best other "
            f"({LABELS.get(v.best_other, v.best_other)}), paired: {v.diff_mean_s:+.2f} s, "
            f"{TIE_CONFIDENCE:.0%} interval [{v.diff_ci_s[0]:+.2f}, {v.diff_ci_s[1]:+.2f}] s; ID3QN at or below MIWT "
            f"in {v.scenarios_at_or_below_miwt} of {v.scenarios} scenarios. Verdict (decision 51: tied = within "
            f"{TIE_RELATIVE:.0%} of the best or the interval holds 0): **{v.outcome}**.")
