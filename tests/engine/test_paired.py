"""The paired comparison of two searches over piles (engine/paired.py)."""

import math

import numpy as np
import pytest
from scipy import stats
from wlplan.engine.paired import pair_up, paired_gain


def test_paired_gain_matches_scipys_paired_t_interval():
    rng = np.random.default_rng(3)
    y = rng.uniform(55, 65, 10)
    x = y * (1 - rng.normal(0.02, 0.01, 10))  # X about 2 % better
    p = paired_gain(x, y)
    g = (y - x) / y
    ci = stats.ttest_1samp(g, 0.0).confidence_interval(0.95)
    assert p.n == 10 and p.mean == pytest.approx(g.mean())
    assert (p.low, p.high) == pytest.approx((ci.low, ci.high))
    assert p.x_wins + p.y_wins == 10 and p.x_wins == int((x < y).sum())
    assert p.significant == (ci.low > 0 or ci.high < 0)


def test_paired_gain_edge_cases():
    assert paired_gain([], []).n == 0 and paired_gain([], []).text() == "—"
    one = paired_gain([9.0], [10.0])
    assert one.mean == pytest.approx(0.1) and math.isnan(one.low) and not one.significant
    assert one.text() == "+10.00 %"
    tie = paired_gain([10.0, 10.0], [10.0, 10.0])
    assert (tie.x_wins, tie.y_wins, tie.mean) == (0, 0, 0.0)
    with pytest.raises(ValueError, match="two \\[n\\] arrays"):
        paired_gain([1.0, 2.0], [1.0])


def test_pair_up_keeps_the_common_piles_in_order():
    x, y = pair_up({2: 1.0, 0: 3.0, "a": 5.0}, {0: 4.0, 2: 2.0, 7: 9.0, "a": 6.0})
    assert x.tolist() == [3.0, 1.0, 5.0] and y.tolist() == [4.0, 2.0, 6.0]
