import numpy as np
import pytest

from models.listup import listup
from models.pile import reference_pile
from models.window import PHI_WINDOW, PSI_WINDOW, cutout, replace


@pytest.fixture(scope="module")
def pile():
    return reference_pile(2)


def test_window_shapes_and_dig_point_location(pile):
    x, y, th = listup(pile)[4]
    w = cutout(pile, (x, y, th), PHI_WINDOW)
    assert w.shape == (52, 52)
    assert cutout(pile, (x, y, th), PSI_WINDOW).shape == (36, 36)
    # Behind the dig point is ground, ahead of it the face rises (rows run forward).
    assert w[:10, 20:32].max() < 0.05
    assert w[40:, 20:32].mean() > 1.0
    # The dig point sits between rows 11 and 12: row 12 is 0.05 m ahead of it.
    assert abs(w[12, 25] - pile.z[int(round((y + 0.05 - pile.origin[1]) / 0.1)),
                                 int(round((x - pile.origin[0]) / 0.1))]) < 0.08


@pytest.mark.parametrize("k", [0, 5, 9])
def test_cutout_replace_roundtrip_is_exact(pile, k):
    pose = listup(pile)[k]
    out = replace(pile, pose, cutout(pile, pose, PHI_WINDOW))
    assert np.abs(out.z - pile.z).max() <= 1e-3
    assert abs(out.volume() - pile.volume()) <= 1e-3 * pile.volume()


def test_replace_writes_the_change_with_the_window_volume(pile):
    pose = listup(pile)[6]
    w = cutout(pile, pose, PHI_WINDOW)
    w2 = w.copy()
    w2[15:30, 16:36] = np.maximum(w2[15:30, 16:36] - 0.3, 0.0)
    out = replace(pile, pose, w2)
    want = float((w2 - w).sum(dtype=np.float64)) * 0.01
    assert out.volume() - pile.volume() == pytest.approx(want, rel=1e-3)
    assert np.abs(cutout(out, pose, PHI_WINDOW) - w2)[18:27, 19:33].max() < 0.05


def test_replace_refuses_bad_windows(pile):
    pose = listup(pile)[0]
    with pytest.raises(ValueError, match="52x52"):
        replace(pile, pose, np.zeros((36, 36)))
    bad = cutout(pile, pose, PHI_WINDOW)
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        replace(pile, pose, bad)
