import numpy as np
import pytest
from wlplan.models.heightfield import Heightfield
from wlplan.models.listup import listup
from wlplan.models.pile import PILE_HEIGHT, reference_pile
from wlplan.models.repose import max_slope
from wlplan.models.scenario import DIG_REGION


@pytest.mark.parametrize("seed", [0, 3, 9])
def test_reference_pile_shape(seed):
    hf = reference_pile(seed)
    assert hf.shape == (180, 320)
    assert abs(float(hf.z.max()) - PILE_HEIGHT) < 0.2
    assert max_slope(hf.z, cell=hf.cell).max() <= np.tan(np.radians(32)) + 0.02
    assert hf.z[:40].max() == 0.0  # the ground in front of the pile is flat


def test_pile_seeds_are_deterministic_and_distinct():
    a, b, c = reference_pile(4), reference_pile(4), reference_pile(5)
    assert np.array_equal(a.z, b.z)
    assert not np.array_equal(a.z, c.z)


@pytest.mark.parametrize("seed", range(10))
def test_listup_on_the_ten_piles(seed):
    hf = reference_pile(seed)
    poses = listup(hf)
    assert 12 <= len(poses) <= 16
    assert DIG_REGION.contains(poses[:, 0], poses[:, 1]).all()
    # The straight front face: headings within 15° of +90° (into the pile, +y).
    straight = (poses[:, 0] > -3.0) & (poses[:, 0] < 7.0)
    assert np.all(np.abs(np.degrees(poses[straight, 2]) - 90.0) < 15.0)
    # 1 m apart along the edge.
    gaps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert np.all(np.abs(gaps - 1.0) < 0.25)
    assert np.array_equal(poses, listup(hf))  # stable order


def test_listup_headings_point_into_the_pile():
    hf = reference_pile(0)
    for x, y, th in listup(hf, region=None):
        ix = int(round((x + 2.0 * np.cos(th) - hf.origin[0]) / hf.cell))
        iy = int(round((y + 2.0 * np.sin(th) - hf.origin[1]) / hf.cell))
        jx = int(round((x - hf.origin[0]) / hf.cell))
        jy = int(round((y - hf.origin[1]) / hf.cell))
        assert hf.z[iy, ix] > hf.z[jy, jx] + 0.3


def test_listup_on_an_empty_map_is_empty():
    hf = Heightfield(np.zeros((50, 50)), (0.0, 0.0))
    assert listup(hf).shape == (0, 3)
