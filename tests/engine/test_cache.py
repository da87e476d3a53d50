import numpy as np
from wlplan.engine.cache import StateCache, eval_key, expand_key, prune, state_hash
from wlplan.models.candidates import Candidates, Settings
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.simulator import A_LOAD_INITIAL, simulate


def test_transposed_digs_far_apart_reach_the_same_state():
    """Loadings whose disturbed areas do not overlap commute bit for bit, so A-then-B and
    B-then-A share one cache entry."""
    hf = reference_pile(0)
    a, b = listup(hf)[0], listup(hf)[-1]
    ab = simulate(simulate(hf, a, A_LOAD_INITIAL).heightfield, b, A_LOAD_INITIAL).heightfield
    ba = simulate(simulate(hf, b, A_LOAD_INITIAL).heightfield, a, A_LOAD_INITIAL).heightfield
    assert state_hash(ab) == state_hash(ba)
    assert state_hash(ab) != state_hash(hf)


def test_keys_depend_on_everything_an_answer_depends_on():
    h = state_hash(reference_pile(0))
    base = eval_key(h, "model-a", "vturn-a", Settings())
    assert base == eval_key(h, "model-a", "vturn-a", Settings())
    assert base != eval_key(h, "model-b", "vturn-a", Settings())
    assert base != eval_key(h, "model-a", "vturn-b", Settings())
    assert base != eval_key(h, "model-a", "vturn-a", Settings(weights=(2.0, 1.0, 4.0)))
    p, a = np.array([0.0, 1.0, 1.5]), np.array(A_LOAD_INITIAL)
    assert expand_key(h, "m", p, a) != expand_key(h, "m", p, a * 0.5)
    # the recipe every store written so far holds: the key tuple's repr, hashed
    from wlplan.engine.cache.keys import CACHE_FORMAT, digest

    fixed = Settings(fixed_action=(1.0, 2.0, 0.5, 0.25))
    assert eval_key(h, "model-a", "vt'a", fixed) == digest(
        repr((CACHE_FORMAT, "eval", h, "model-a", "vt'a", fixed)))


def test_disk_entries_survive_a_new_process_and_prune_caps_the_store(tmp_path):
    c = Candidates(np.ones((4, 3)), np.zeros((4, 4)), np.full((4, 3), 2.0), np.full((4, 4), 3.0))
    assert np.array_equal(Candidates.from_rows(c.to_rows()).to_rows(), c.to_rows())
    cache = StateCache(tmp_path / "c.zarr")
    hf = reference_pile(1)
    for i in range(6):
        cache.put_child(f"{i:064x}", hf)
    cache.put_eval("e" * 64, c)
    assert StateCache(tmp_path / "c.zarr").get_eval("e" * 64) is None  # not flushed yet
    cache.flush()
    fresh = StateCache(tmp_path / "c.zarr")
    assert np.array_equal(fresh.get_child(f"{3:064x}", hf).z, hf.z)
    assert np.array_equal(fresh.get_eval("e" * 64).to_rows(), c.to_rows())
    assert fresh.stats.hits_disk == 2
    removed, used = prune(tmp_path / "c.zarr", 1)
    assert removed == 2 and used < 10_000  # both segments; the index and metadata remain
    assert StateCache(tmp_path / "c.zarr").get_eval("e" * 64) is None


def test_one_pass_hashes_equal_the_two_separate_ones(tmp_path):
    """A state's key and its stored checksum come from one XXH3-128 pass
    (engine.cache.keys.state_digests): both must equal what separate passes give, so
    every store stays readable and a state read from disk keeps its key."""
    from wlplan.engine.cache.keys import checksum
    from wlplan.models.heightfield import Heightfield

    hf = reference_pile(2)
    fresh = Heightfield(np.array(hf.z), hf.origin, hf.cell)  # nothing remembered yet
    cache = StateCache(tmp_path / "c.zarr")
    cache.put_child("a" * 64, fresh)
    cache.flush()
    line = (tmp_path / "c.zarr" / "index.jsonl").read_text().splitlines()[0]
    assert f'"h": "{checksum(hf.z)}"' in line
    again = StateCache(tmp_path / "c.zarr").get_child("a" * 64, hf)
    assert "_content_hash" in again.__dict__  # finished from the checksum's pass
    import xxhash

    key = xxhash.xxh3_128(hf.z.tobytes() + repr((hf.z.shape, hf.origin, hf.cell)).encode())
    check = xxhash.xxh3_128(hf.z.tobytes() + repr((hf.z.dtype.str, hf.z.shape)).encode())
    assert again.__dict__["_content_hash"] == state_hash(fresh) == key.hexdigest()
    assert checksum(hf.z) == check.hexdigest()


def _cands(v):
    return Candidates(np.full((2, 3), v), np.zeros((2, 4)), np.full((2, 3), v), np.zeros((2, 4)))


def test_two_caches_on_one_store_never_share_a_segment(tmp_path):
    """Two jobs sharing a --cache open it at the same point; each takes its segment names
    by creating their folders, so neither deletes the other's data (both used to write
    seg-000001, the second overwrite removing the first's entries)."""
    a, b = StateCache(tmp_path / "c.zarr"), StateCache(tmp_path / "c.zarr")
    a.put_eval("a" * 64, _cands(1.0))
    b.put_eval("b" * 64, _cands(2.0))
    a.flush()
    b.flush()
    fresh = StateCache(tmp_path / "c.zarr")
    assert np.array_equal(fresh.get_eval("a" * 64).to_rows(), _cands(1.0).to_rows())
    assert np.array_equal(fresh.get_eval("b" * 64).to_rows(), _cands(2.0).to_rows())
    assert fresh.stats.corrupt == 0


def test_an_append_after_a_torn_index_line_is_kept(tmp_path):
    """A run killed mid-append leaves a last line without its newline; the next append
    starts a new line instead of being glued to it (and skipped with it)."""
    a = StateCache(tmp_path / "c.zarr")
    a.put_eval("a" * 64, _cands(1.0))
    a.flush()
    index = tmp_path / "c.zarr" / "index.jsonl"
    index.write_text(index.read_text() + '{"k": "evals/' + "x" * 20)  # torn
    b = StateCache(tmp_path / "c.zarr")
    b.put_eval("b" * 64, _cands(2.0))
    b.flush()
    fresh = StateCache(tmp_path / "c.zarr")
    assert np.array_equal(fresh.get_eval("a" * 64).to_rows(), _cands(1.0).to_rows())
    assert np.array_equal(fresh.get_eval("b" * 64).to_rows(), _cands(2.0).to_rows())


def test_prune_removes_unindexed_segments_first(tmp_path):
    """A segment no index line points to (a killed run's) is garbage: prune takes it
    before any entry, and `wlplan cache` names it (run as users run it: the command's
    smoke test)."""
    from wlplan.engine.cache import unindexed_segments

    from tests.cli import wlplan_process

    a = StateCache(tmp_path / "c.zarr")
    a.put_eval("a" * 64, _cands(1.0))
    a.flush()
    stray = tmp_path / "c.zarr" / "evals" / "seg-000009"
    stray.mkdir()
    (stray / "c").write_bytes(b"\0" * 200_000)
    assert unindexed_segments(tmp_path / "c.zarr") == [stray]
    r = wlplan_process("cache", tmp_path / "c.zarr")
    assert r.returncode == 0, r.stderr
    assert "1 unindexed segments left by interrupted runs" in r.stdout
    removed, _ = prune(tmp_path / "c.zarr", 100_000)
    assert removed == 1 and not stray.exists()
    kept = StateCache(tmp_path / "c.zarr").get_eval("a" * 64)
    assert np.array_equal(kept.to_rows(), _cands(1.0).to_rows())  # the indexed entry, intact


def test_a_damaged_segment_names_a_few_entries_and_counts_all(tmp_path, caplog):
    """Hundreds of entries of one damaged segment would be hundreds of log lines: the
    first few are named, every one is counted (and recomputed by the caller)."""
    import logging

    from wlplan.engine.cache.store import CORRUPT_LOGGED

    a = StateCache(tmp_path / "c.zarr")
    for i in range(CORRUPT_LOGGED + 4):
        a.put_eval(f"{i:064x}", _cands(float(i)))
    a.flush()
    for f in (tmp_path / "c.zarr" / "evals").glob("seg-*/c/**/*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    fresh = StateCache(tmp_path / "c.zarr")
    with caplog.at_level(logging.WARNING, logger="wlplan.engine.cache"):
        assert all(fresh.get_eval(f"{i:064x}") is None for i in range(CORRUPT_LOGGED + 4))
    assert fresh.stats.corrupt == CORRUPT_LOGGED + 4
    lines = [r for r in caplog.records if "is corrupt" in r.getMessage()]
    assert len(lines) == CORRUPT_LOGGED and "counted in job.json" in lines[-1].getMessage()


def test_a_child_is_kept_as_its_box_and_rebuilt_exactly_from_its_parent(tmp_path):
    """A loading's child is stored as the box it changed (a small part of the map on disk)
    and read back in a new process from its parent bit for bit, with the state hash a
    fresh pass gives; under another parent it is a miss, counted as corrupt."""
    from wlplan.engine.cache.store import disk_usage, read_index
    from wlplan.models.heightfield import Heightfield
    from wlplan.workers.evaluation import child_of

    parent = reference_pile(0)
    z = parent.z.copy()
    z[40:60, 100:130] += 0.25
    kid = child_of(parent, Heightfield(z, parent.origin, parent.cell))
    assert kid.box.shape == (20, 30) and (kid.r0, kid.c0) == (40, 100)
    cache = StateCache(tmp_path / "c.zarr")
    cache.put_child("a" * 64, kid.state, (kid.r0, kid.c0, kid.box))
    assert np.array_equal(cache.get_child("a" * 64, parent).z, z)  # from memory
    cache.flush()
    (entry,) = read_index(tmp_path / "c.zarr" / "index.jsonl").values()
    assert entry["r"] == [40, 100, 20, 30]
    assert disk_usage(tmp_path / "c.zarr" / "children") < parent.z.nbytes / 20
    fresh = StateCache(tmp_path / "c.zarr")
    got = fresh.get_child("a" * 64, parent)
    assert np.array_equal(got.z, z) and fresh.stats.hits_disk == 1
    assert state_hash(got) == state_hash(Heightfield(z, parent.origin, parent.cell))
    other = StateCache(tmp_path / "c.zarr")
    assert other.get_child("a" * 64, reference_pile(1)) is None  # not its parent
    assert (other.stats.corrupt, other.stats.misses, other.stats.hits_disk) == (1, 1, 0)
