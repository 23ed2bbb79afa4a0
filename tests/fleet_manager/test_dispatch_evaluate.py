"""The evaluation's verdict on ID3QN (decision 51): overall means, the paired interval, best / tied / worse."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from fleet_manager.dispatch.evaluate import InstanceResult, format_verdict, verdict


def _results(offsets_s: list[float], rng_seed: int = 0) -> list[InstanceResult]:
    """Two scenarios x len(offsets) instances: batch b, nearest b + 3, MIWT b + 5, ID3QN b + offset."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for q, lam in ((3, 80.0), (5, 120.0)):
        for i, off in enumerate(offsets_s):
            base = float(rng.uniform(10.0, 20.0))
            for name, t in (("batch", base), ("nearest", base + 3.0), ("miwt", base + 5.0), ("id3qn", base + off)):
                out.append(InstanceResult(q, lam, i, name, t, 400.0, 10, 0, 0.3))
    return out


def test_verdict_best_tied_and_worse() -> None:
    best = verdict(_results([-0.5, -0.4, -0.6, -0.5]))
    assert best is not None and best.best and best.outcome == "best" and best.best_other == "batch"
    assert best.instances == 8 and best.scenarios_at_or_below_miwt == 2 and best.scenarios == 2
    assert best.diff_mean_s == pytest.approx(-0.5)
    # worse by 1 s everywhere: outside 2 % of ~15 s and the paired interval is [+1, +1]
    worse = verdict(_results([1.0, 1.0, 1.0, 1.0]))
    assert worse is not None and worse.outcome == "worse" and worse.diff_ci_s == pytest.approx((1.0, 1.0))
    # worse by 0.1 s on average: within 2 %
    assert verdict(_results([0.1, 0.1, 0.1, 0.1])).outcome == "tied"  # type: ignore[union-attr]
    # worse by 1 s on average but noisy: the interval holds 0
    noisy = verdict(_results([4.0, -2.0, 3.0, -1.0]))
    assert noisy is not None and noisy.outcome == "tied" and noisy.diff_ci_s[0] < 0.0 < noisy.diff_ci_s[1]
    d = [4.0, -2.0, 3.0, -1.0] * 2
    half = stats.t.ppf(0.975, len(d) - 1) * np.std(d, ddof=1) / np.sqrt(len(d))
    assert noisy.diff_ci_s == pytest.approx((1.0 - half, 1.0 + half))
    assert "**tied**" in format_verdict(noisy) and "batch (LSA)" in format_verdict(noisy)


def test_no_verdict_without_id3qn() -> None:
    assert verdict([r for r in _results([0.0]) if r.strategy != "id3qn"]) is None
