import numpy as np
import pytest
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield, check_pose


def test_valid_heightfield_is_float32_and_read_only():
    hf = Heightfield(np.ones((4, 5), dtype=np.float64), (0.0, 0.0))
    assert hf.z.dtype == np.float32 and hf.shape == (4, 5)
    with pytest.raises(ValueError):
        hf.z[0, 0] = 2.0
    assert hf.volume() == pytest.approx(20 * 0.01)


@pytest.mark.parametrize(
    "z, message",
    [
        (np.ones(5), "2-D"),
        (np.ones((2, 2, 2)), "2-D"),
        (np.array([[1.0, np.nan], [0.0, 0.0]]), "non-finite"),
        (np.array([[1.0, np.inf], [0.0, 0.0]]), "non-finite"),
        (np.array([[1.0, -0.5], [0.0, 0.0]]), "negative"),
        (np.array([["a", "b"], ["c", "d"]]), "real numbers"),
        (np.ones((1, 5)), "at least 2x2"),
        (np.array([[1.0, 1e30], [0.0, 0.0]]), "above 100 m"),
    ],
)
def test_bad_heightfields_say_what_is_wrong(z, message):
    with pytest.raises(InputError, match=message):
        Heightfield(z, (0.0, 0.0))


def test_pose_off_the_map_is_refused():
    hf = Heightfield(np.zeros((10, 10)), (0.05, 0.05))  # covers 0..1 m
    assert check_pose(hf, (0.5, 0.5, 0.0)) == (0.5, 0.5, 0.0)
    with pytest.raises(InputError, match="off the map"):
        check_pose(hf, (2.0, 0.5, 0.0))
    with pytest.raises(InputError, match="finite"):
        check_pose(hf, (np.nan, 0.5, 0.0))
    with pytest.raises(InputError, match="three numbers"):
        check_pose(hf, (0.5, 0.5))


def test_cli_headings_wrap_exactly():
    import math

    from wlplan.engine.commands._args import pose_from_args

    assert pose_from_args(0, 1, 450)[2] == pytest.approx(math.pi / 2, abs=1e-15)
    assert pose_from_args(0, 1, -270)[2] == pytest.approx(math.pi / 2, abs=1e-15)
    assert abs(pose_from_args(0, 1, 1e300)[2]) <= math.pi  # not cos(1.7e298)


def test_a_patched_state_is_with_box_made_where_read_and_pickles_its_ancestors_once():
    import pickle

    from wlplan.models.digest import state_digests, state_hash

    rng = np.random.default_rng(4)
    root = Heightfield(rng.uniform(0.0, 3.0, (60, 80)), (-1.0, 2.0))
    a_box, b_box = rng.uniform(0.0, 3.0, (5, 7)), rng.uniform(0.0, 3.0, (4, 9))
    a, b = root.patched(10, 20, a_box), None
    b = a.patched(12, 15, b_box)  # a chain: root -> a -> b, the boxes overlapping
    eager = root.with_box(10, 20, a_box).with_box(12, 15, b_box)
    assert np.array_equal(b.z, eager.z) and not b.z.flags.writeable
    assert b.shape == eager.shape and b.extent == eager.extent and b.origin == eager.origin
    assert state_hash(b) == state_hash(eager)
    # digests remembered on a state travel with it; the map travels once per pickle
    kids = [a.patched(0, 0, np.full((2, 2), float(k))) for k in range(20)]
    sent = [state_digests(k) for k in kids]
    blob = pickle.dumps(tuple(kids), protocol=5)
    assert len(blob) < 2 * root.z.nbytes  # not 20 maps
    back = pickle.loads(blob)
    assert [(k._content_hash, k._entry_digest) for k in back] == sent
    assert all(np.array_equal(k.z, e.z) for k, e in zip(back, kids, strict=True))
    # a box that leaves the map, or heights a state may not hold, are refused
    with pytest.raises(ValueError, match="off the 60 x 80 map"):
        root.patched(58, 0, np.ones((5, 5)))
    with pytest.raises(InputError, match="negative"):
        root.patched(0, 0, -np.ones((2, 2)))
