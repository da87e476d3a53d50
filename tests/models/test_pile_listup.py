import numpy as np
import pytest
from wlplan.models.heightfield import Heightfield
from wlplan.models.listup import listup, pile_edge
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


def test_the_edge_smoothing_is_scipys_gaussian_filter_bit_for_bit():
    """listup smooths the edge as gaussian_filter1d does (mode "wrap"), to the bit, without
    importing scipy.ndimage: on the ten piles, and on random polylines as short as three
    points (the kernel then wraps round them several times)."""
    import math

    from scipy.ndimage import gaussian_filter1d
    from wlplan.models.listup import EDGE_SMOOTHING, _smoothed, edge_headings

    for seed in range(10):
        edge = pile_edge(reference_pile(seed))
        want = gaussian_filter1d(edge.T, EDGE_SMOOTHING / 0.1, axis=1, mode="wrap")
        assert np.array_equal(_smoothed(edge, EDGE_SMOOTHING), want), seed
    rng = np.random.default_rng(0)
    for n in (3, 10, 81, 1000):
        for smoothing in (0.3, 1.0, 2.0):
            line = rng.normal(scale=10.0, size=(n, 2))
            want = gaussian_filter1d(line.T, smoothing / 0.1, axis=1, mode="wrap")
            assert np.array_equal(_smoothed(line, smoothing), want), (n, smoothing)
    edge = pile_edge(reference_pile(3))
    sxy = gaussian_filter1d(edge.T, EDGE_SMOOTHING / 0.1, axis=1, mode="wrap")
    t = np.roll(sxy, -1, axis=1) - np.roll(sxy, 1, axis=1)  # central differences, cyclic
    assert np.array_equal(edge_headings(edge), np.arctan2(t[1], t[0]) + math.pi / 2)


def test_a_clockwise_contour_becomes_the_same_counter_clockwise_edge():
    """A pile mirrored top to bottom: OpenCV's contour runs the other way round and the
    edge is reversed in place, keeping its start point, and as many poses are listed."""
    hf = reference_pile(0)
    flipped = Heightfield(np.ascontiguousarray(hf.z[::-1]), hf.origin)
    edge = pile_edge(flipped)
    x, y = edge[:, 0], edge[:, 1]
    assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # counter-clockwise
    assert len(listup(flipped, region=None)) == len(listup(hf, region=None))


def test_planning_imports_neither_scipy_ndimage_nor_interpolate():
    """listup and the V-turn table's look-up run in every planning process; scipy.ndimage
    and scipy.interpolate are 0.4-0.6 s of a process's start, so they stay out of it."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from wlplan.models.listup import listup\n"
            "from wlplan.models.pile import reference_pile\n"
            "from wlplan.models.vturn_table import VTurnTable\n"
            "poses = listup(reference_pile(0))\n"
            "VTurnTable.open_or_build(progress=False).lookup(poses, np.full(len(poses), 4e3))\n"
            "print(sorted(m for m in ('scipy.ndimage', 'scipy.interpolate') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
