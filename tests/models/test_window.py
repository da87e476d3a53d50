import numpy as np
import pytest
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.window import PHI_WINDOW, PSI_WINDOW, cutout, replace


@pytest.fixture(scope="module")
def pile():
    return reference_pile(2)


def test_window_shapes_and_dig_point_location(pile):
    x, y, th = listup(pile)[4]
    w = cutout(pile, (x, y, th), PHI_WINDOW)
    assert w.shape == (52, 52)
    w_psi = cutout(pile, (x, y, th), PSI_WINDOW)
    assert w_psi.shape == (36, 36)
    # Behind the dig point is ground (ψ's first 6 rows), ahead of it the face rises
    # (rows run forward).
    assert w_psi[:4, 12:24].max() < 0.05
    assert w[40:, 20:32].mean() > 1.0
    # The dig point is on Φ's back edge: row 0 is 0.05 m ahead of it.
    assert abs(w[0, 25] - pile.z[int(round((y + 0.05 - pile.origin[1]) / 0.1)),
                                int(round((x - pile.origin[0]) / 0.1))]) < 0.08


@pytest.mark.parametrize("spec", [PHI_WINDOW, PSI_WINDOW], ids=["phi", "psi"])
@pytest.mark.parametrize("k", [0, 5, 9])
def test_cutout_replace_roundtrip_is_exact(pile, k, spec):
    # exact by design: replace resamples only the change, and an unchanged window has none
    pose = listup(pile)[k]
    out = replace(pile, pose, cutout(pile, pose, spec), spec)
    assert np.array_equal(out.z, pile.z)
    assert out.volume() == pile.volume()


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


def _replace_on_the_whole_map(hf, pose, window, spec=PHI_WINDOW):
    """The reference: the change resampled onto every cell of the map."""
    import cv2
    from wlplan.models.window import _local_to_pixel

    delta_local = window - cutout(hf, pose, spec)
    m = cv2.invertAffineTransform(_local_to_pixel(hf, pose, spec))
    ny, nx = hf.shape
    delta = cv2.warpAffine(delta_local, m, (nx, ny),
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0).astype(np.float64)
    want = float(delta_local.sum(dtype=np.float64)) * spec.cell**2 / hf.cell**2
    mag = np.abs(delta)
    delta += (want - delta.sum()) * mag / mag.sum()
    return np.maximum(hf.z + delta, 0.0).astype(np.float32), delta


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_replace_on_the_footprint_equals_the_whole_map(seed):
    from wlplan.models.window import footprint

    hf = reference_pile(seed)
    rng = np.random.default_rng(seed)
    for pose in listup(hf)[::3]:
        w = cutout(hf, pose, PHI_WINDOW)
        w2 = np.maximum(w - rng.uniform(0.0, 0.4, w.shape).astype(np.float32), 0.0)
        want, delta = _replace_on_the_whole_map(hf, pose, w2)
        iy0, iy1, ix0, ix1 = footprint(hf, pose)
        outside = np.ones(hf.shape, bool)
        outside[iy0:iy1, ix0:ix1] = False
        assert not delta[outside].any()  # the box holds every changed cell
        got = replace(hf, pose, w2)
        # Not guaranteed bit for bit (the box's translation is rounded anew, and its
        # sums run in another order), but measured equal on every pose of piles 0-5.
        assert np.abs(got.z - want).max() <= 1e-6


@pytest.mark.parametrize("spec", [PSI_WINDOW, PHI_WINDOW])
def test_batched_cutouts_are_cutout_bit_for_bit(spec):
    """cutouts (all affine maps at once) equals cutout row by row, across piles; a pose
    off the map is refused with check_pose's message."""
    from wlplan.models.errors import InputError
    from wlplan.models.window import cutouts

    piles, poses = [], []
    for seed in (0, 4, 7):
        hf = reference_pile(seed)
        for p in listup(hf, region=None):
            piles.append(hf)
            poses.append(p)
    poses = np.array(poses)
    want = np.stack([cutout(h, p, spec) for h, p in zip(piles, poses, strict=True)])
    got = cutouts(piles, poses, spec)
    assert got.dtype == np.float32 and np.array_equal(got, want)
    assert cutouts([], np.zeros((0, 3)), spec).shape == (0, spec.n, spec.n)
    with pytest.raises(InputError, match="off the map"):
        cutouts(piles[:2], np.array([poses[0], [1e3, 0.0, 0.0]]), spec)
