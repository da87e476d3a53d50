import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.simulator import A_LOAD_INITIAL, simulate
from wlplan.workers.evaluation import apply_patch, diff_patch


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 30), st.integers(0, 30))
def test_patch_round_trip_is_exact_and_minimal(seed, h, w):
    rng = np.random.default_rng(seed)
    parent = rng.random((31, 37)).astype(np.float32)
    child = parent.copy()
    r0, c0 = rng.integers(0, 31 - min(h, 30)), rng.integers(0, 37 - min(w, 30))
    child[r0 : r0 + h, c0 : c0 + w] += 1.0
    patch = diff_patch(parent, child)
    assert np.array_equal(apply_patch(parent, patch), child)
    assert patch[4].size == h * w  # exactly the changed box, nothing more
    assert not np.shares_memory(apply_patch(parent, patch), parent)


def test_a_loading_patch_is_small_and_exact():
    hf = reference_pile(0)
    child = simulate(hf, listup(hf)[3], A_LOAD_INITIAL).heightfield
    patch = diff_patch(hf.z, child.z)
    assert np.array_equal(apply_patch(hf.z, patch), child.z)
    assert 0 < patch[4].size < hf.z.size / 10


def test_a_workers_child_carries_the_digests_a_fresh_pass_gives():
    """A worker sends a child as its box and digests; rebuilt from the parent it is the
    child bit for bit, and the digests it carries are those of a fresh pass."""
    from wlplan.engine.cache import state_hash
    from wlplan.engine.cache.keys import state_checksum
    from wlplan.models.digest import state_digests
    from wlplan.models.heightfield import Heightfield
    from wlplan.workers.evaluation import rebuild_child

    hf = reference_pile(0)
    child = simulate(hf, listup(hf)[3], A_LOAD_INITIAL).heightfield
    kid = rebuild_child(hf, (*diff_patch(hf.z, child.z), state_digests(child)))
    assert np.array_equal(kid.state.z, child.z) and kid.state.origin == child.origin
    assert np.array_equal(hf.z[: kid.r0], kid.state.z[: kid.r0])  # the parent's outside
    fresh = Heightfield(child.z.copy(), child.origin, child.cell)  # no digests yet
    assert state_hash(kid.state) == state_hash(fresh)
    assert state_checksum(kid.state) == state_checksum(fresh)
