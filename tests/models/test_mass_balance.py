import numpy as np
import pytest
from wlplan.models.errors import InputError
from wlplan.models.mass_balance import SCALE_BOUNDS, balance_removal

CELL = 0.1


def _windows(seed: int, b: int = 4, n: int = 12):
    rng = np.random.default_rng(seed)
    before = rng.uniform(1.0, 2.0, (b, n, n))
    dz = np.zeros_like(before)
    dz[:, 3:8, 2:9] = -rng.uniform(0.05, 0.3, (b, 5, 7))  # the cut
    dz[:, 9:11, 2:9] = rng.uniform(0.0, 0.05, (b, 2, 7))  # soil pushed aside
    return before, before + dz


def _removed(before, after):
    return (before - after).sum(axis=(1, 2)) * CELL**2


def test_removes_the_target_volume_and_keeps_the_gains():
    before, after = _windows(0)
    target = _removed(before, after) * np.array([0.8, 1.0, 1.1, 1.3])
    out = balance_removal(before, after, target, cell=CELL)
    assert np.allclose(_removed(before, out), target, rtol=1e-5)
    gained = after > before
    assert np.allclose(out[gained], after[gained], atol=1e-6)
    assert np.array_equal(out[after == before], before[after == before].astype(np.float32))


def test_scale_is_bounded_and_heights_stay_non_negative():
    before, after = _windows(1)
    cut = -np.minimum(after - before, 0).sum(axis=(1, 2)) * CELL**2
    gain = np.maximum(after - before, 0).sum(axis=(1, 2)) * CELL**2
    out = balance_removal(before, after, 100 * cut, cell=CELL)
    assert np.allclose(_removed(before, out), SCALE_BOUNDS[1] * cut - gain, rtol=1e-5)
    out = balance_removal(before, after, np.zeros(len(before)), cell=CELL)
    assert np.allclose(_removed(before, out), SCALE_BOUNDS[0] * cut - gain, rtol=1e-5)
    deep = balance_removal(np.full((1, 4, 4), 0.1), np.zeros((1, 4, 4)), np.array([1.0]),
                           cell=CELL)
    assert (deep >= 0).all()


def test_a_row_without_a_cut_is_left_alone():
    before = np.ones((1, 5, 5))
    after = before.copy()
    after[0, 2, 2] = 1.2
    out = balance_removal(before, after, np.array([0.5]), cell=CELL)
    assert np.allclose(out, after)


@pytest.mark.parametrize("bad", ["shape", "removed", "nan"])
def test_bad_input_is_an_input_error(bad):
    before, after = _windows(2)
    removed = np.ones(len(before))
    if bad == "shape":
        after = after[:, :-1]
    elif bad == "removed":
        removed = removed[:-1]
    else:
        after[0, 0, 0] = np.nan
    with pytest.raises(InputError):
        balance_removal(before, after, removed, cell=CELL)
