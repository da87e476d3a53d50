"""Content-addressed cache of evaluations and Φ expansions: in memory (LRU) and in Zarr.

Keys are SHA-256 digests of everything an answer depends on: the pile state's
bytes, the world model's identity, the V-turn table's hash and the search
settings (for evaluations), or the state, pose and action (for expansions).
So shared subtrees, a chosen child's rollout reused next cycle, transposed
action orders and whole depth sweeps all land on the same entries.

On disk, entries are written in segments (one Zarr array per round and kind),
and ``index.jsonl`` holds each entry's place and the SHA-256 of its bytes; a
read that fails or does not match is reported and treated as a miss (the
caller recomputes and overwrites), never used.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from wlplan.models.atomic import write_text
from wlplan.models.candidates import ROW, Candidates, Settings
from wlplan.models.digest import digest

log = logging.getLogger(__name__)

CACHE_FORMAT = "wlplan-cache-1"
_CORRUPT_LOGGED = 5  # corrupt entries named in the log; the rest are only counted
_DECODED_BYTES = 64 << 20  # decoded evals segments kept for reads (see StateCache._rows)


@dataclass(frozen=True)
class _Packed:
    """A pile state held compressed in the memory cache (lossless: Blosc LZ4, byte shuffle).

    A pile map is mostly flat ground: a state packs ~4.6× smaller in 0.1 ms and
    unpacks in 0.03 ms, so the same memory budget holds ~4× the states, and a read
    that would otherwise go to disk (≈ 1.2–2 ms through Zarr) stays in memory. Used
    once the budget is full (the 390-search study: 92,646 reads from Zarr → 22,790).
    """

    data: bytes
    shape: tuple
    dtype: str

    @property
    def nbytes(self) -> int:
        return len(self.data)


def _children_codec():
    """The Zarr codec of stored pile states: the memory cache's Blosc LZ4 + byte shuffle."""
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")


def _codec():
    global _CODEC
    if _CODEC is None:
        _single_threaded_blosc()
        try:
            from numcodecs import Blosc

            _CODEC = Blosc(cname="lz4", clevel=5, shuffle=Blosc.SHUFFLE)
        except ImportError:  # numcodecs comes with zarr; without it states stay as they are
            _CODEC = False
    return _CODEC


_CODEC = None


def _single_threaded_blosc() -> None:
    """Blosc in this process on one thread. It defaults to one thread per core, and the
    cache's compression then competes with the workers for the cores they are pinned
    to: an interleaved A/B on a 12-search job measured the job graph 36.0–36.5 s with
    one thread against 37.3–41.2 s with two."""
    try:
        import numcodecs.blosc

        numcodecs.blosc.set_nthreads(1)
    except (ImportError, AttributeError):
        pass


def _pack(a: np.ndarray):
    codec = _codec()
    if not codec:
        return a
    return _Packed(bytes(codec.encode(a)), a.shape, a.dtype.str)


def _unpack(v) -> np.ndarray:
    if not isinstance(v, _Packed):
        return v
    return np.frombuffer(_codec().decode(v.data), dtype=np.dtype(v.dtype)).reshape(v.shape)


def state_hash(hf) -> str:
    """Content hash of a pile state: its heights' bytes, shape, origin and cell size.

    Remembered on the state: a Heightfield's heights are read-only, and the
    coordinator asks for the same state's hash several times per round.
    """
    known = getattr(hf, "__dict__", {}).get("_content_hash")
    if known is not None:
        return known
    return _hash_state(hf, hashlib.sha256(np.ascontiguousarray(hf.z)))[0]


def _hash_state(hf, base) -> tuple[str, str]:
    """(state hash, stored-entry checksum) of ``hf`` from ``base``, SHA-256 of its heights.

    Both hashes start with the heights' bytes, so one pass over them serves both:
    the driver hashes every new pile state once for its key and once more for the
    checksum it is stored with (~0.3 ms each), and its CPU is the workers' on a
    2-core machine. The checksum equals ``_digest(hf.z)``, so stores stay readable.
    """
    z = hf.z
    key = base.copy()
    key.update(repr((z.shape, hf.origin, hf.cell)).encode())
    out = key.hexdigest(), _finish_digest(base, z)
    if not z.flags.writeable:
        object.__setattr__(hf, "_content_hash", out[0])
        object.__setattr__(hf, "_entry_digest", out[1])
    return out


def _entry_digest(hf) -> str:
    """``_digest(hf.z)``, remembered beside the state hash (see :func:`_hash_state`)."""
    known = getattr(hf, "__dict__", {}).get("_entry_digest")
    if known is not None:
        return known
    return _hash_state(hf, hashlib.sha256(np.ascontiguousarray(hf.z)))[1]


def eval_key(state: str, model_id: str, vturn_id: str, settings: Settings) -> str:
    return digest(repr((CACHE_FORMAT, "eval", state, model_id, vturn_id, settings)))


def expand_key(state: str, model_id: str, pose: np.ndarray, a_load: np.ndarray) -> str:
    return digest(repr((CACHE_FORMAT, "expand", state, model_id)),
                  np.asarray(pose, np.float64), np.asarray(a_load, np.float64))


@dataclass
class CacheStats:
    hits_memory: int = 0
    hits_disk: int = 0
    misses: int = 0
    corrupt: int = 0
    writes: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class StateCache:
    """Two-level cache: an LRU dict capped in bytes, over an optional Zarr store.

    On disk, the entries computed in one coordinator round are written together
    by :meth:`flush` as one *segment* per kind (an [K, ...] Zarr array, one chunk
    per pile state), then appended to ``index.jsonl`` (key → segment, rows,
    SHA-256). A segment whose write was interrupted is never indexed, so it is
    never read; an indexed entry whose bytes no longer match is reported and
    recomputed.
    """

    def __init__(self, path: Path | None = None, *, memory_bytes: int = 512 << 20):
        self.path = None if path is None else Path(path)
        self.memory_bytes = memory_bytes
        self._mem: OrderedDict[str, tuple] = OrderedDict()
        self._mem_size = 0
        self._compress = False  # pile states packed in memory once the budget is reached
        self._pending: dict[str, list] = {"evals": [], "children": []}
        self._index: dict[str, dict] = {}
        self.stats = CacheStats()
        self._root = None
        self._open: dict[str, object] = {}  # segment -> open Zarr array (see _segment)
        self._decoded: OrderedDict[str, np.ndarray] = OrderedDict()  # see _rows
        self._decoded_size = 0
        self._executor = None  # one background writer thread, made on first use
        self._writer = None  # its pending write, if any
        if self.path is not None:
            _single_threaded_blosc()
            # Read and check everything before writing anything: a folder that is not a
            # cache (someone's pile store, a results folder) or is damaged is refused
            # untouched.
            self._root = _open_store(self.path)
            self._index = _read_index(self.path / "index.jsonl")
            self._segments = 1 + max((int(e["s"][4:]) for e in self._index.values()),
                                     default=0)

    # --- public face --------------------------------------------------------------------

    def get_eval(self, key: str) -> Candidates | None:
        hit = self._get("evals", key)
        return None if hit is None else Candidates.from_rows(hit[0])

    def put_eval(self, key: str, c: Candidates) -> None:
        self._put("evals", key, c.to_rows(), {})

    def get_child(self, key: str, like) -> object | None:
        """The cached child heightfield (on the grid of ``like``), or None."""
        hit = self._get("children", key)
        if hit is None:
            return None
        from wlplan.models.heightfield import Heightfield

        hf = Heightfield(hit[0], like.origin, like.cell)
        base = hit[1].get("sha256")
        if base is not None:  # read from disk: the checksum's pass also gives the state hash
            _hash_state(hf, base.copy())
        return hf

    def put_child(self, key: str, hf) -> None:
        self._put("children", key, hf.z, {}, digest=_entry_digest(hf))

    def flush(self, *, wait: bool = True) -> None:
        """Write the entries put since the last flush to disk (one segment per kind).

        ``wait=False`` hands the write to a background thread and returns at once:
        compressing and hashing a round's piles (~0.1 s per 100 states) then overlaps
        with the workers' next round instead of delaying it. Writes stay in order (the
        next flush waits for the previous one), and an error in one is raised by the
        next flush.
        """
        if self._root is None:
            return
        self._wait_writer()
        jobs = []
        for group, items in self._pending.items():
            if items:
                jobs.append((group, self._reserve(group), items))
        self._pending = {"evals": [], "children": []}
        if not jobs:
            return
        if wait:
            self._write(jobs)
            return
        if self._executor is None:
            from concurrent.futures import ThreadPoolExecutor

            self._executor = ThreadPoolExecutor(1, thread_name_prefix="cache-writer")
        self._writer = self._executor.submit(self._write, jobs)

    def _reserve(self, group: str) -> str:
        """A new segment name, taken by creating its folder: another process sharing the
        store (``--cache`` across jobs) can never get the same one, and an unindexed
        folder a killed run left behind is skipped, never overwritten."""
        while True:
            name = f"seg-{self._segments:06d}"
            self._segments += 1
            try:
                os.mkdir(self.path / group / name)
                return name
            except FileExistsError:
                continue

    def _wait_writer(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.result()

    def _write(self, jobs: list) -> None:
        lines = []
        for group, name, items in jobs:
            lines += self._write_segment(group, name, items)
        with _locked(self.path), open(self.path / "index.jsonl", "ab+") as f:
            # A run killed mid-append can leave a last line without its newline: start
            # on a fresh line, or this append would be glued to it and lost with it.
            f.seek(0, os.SEEK_END)
            torn = f.tell() > 0 and (f.seek(-1, os.SEEK_END), f.read(1))[1] != b"\n"
            f.write((("\n" if torn else "") + "".join(json.dumps(e) + "\n" for e in lines))
                    .encode())
            f.flush()
            os.fsync(f.fileno())
        for e in lines:
            self._index[e["k"]] = e

    def __len__(self) -> int:
        return len(self._mem)

    @property
    def memory_size(self) -> int:
        """Bytes the in-memory entries take (pile states count compressed)."""
        return self._mem_size

    # --- mechanics ----------------------------------------------------------------------

    def _get(self, group: str, key: str):
        mk = group + "/" + key
        if mk in self._mem:
            self._mem.move_to_end(mk)
            self.stats.hits_memory += 1
            data, attrs = self._mem[mk]
            return _unpack(data), attrs
        if self._root is not None and mk in self._index:
            got = self._read(group, key, self._index[mk])
            if got is not None:
                self.stats.hits_disk += 1
                self._remember(mk, got)
                return got
        self.stats.misses += 1
        return None

    def _read(self, group: str, key: str, entry: dict):
        try:
            attrs = {}
            if group == "children":
                data = np.ascontiguousarray(self._segment(group, entry["s"])[entry["a"]])
                # kept so that get_child can finish the state hash from the same pass
                attrs["sha256"] = base = hashlib.sha256(data)
                ok = entry["h"] == _finish_digest(base.copy(), data)
            else:
                data = self._rows(entry["s"])[entry["a"] : entry["b"]]
                ok = entry["h"] == _digest(data)
            why = "checksum mismatch"
        except Exception as exc:  # a damaged entry can fail in many ways; none is usable
            ok, data, why = False, None, repr(exc)
        if not ok:
            self.stats.corrupt += 1
            # a damaged segment spoils hundreds of entries: name a few, count them all
            if self.stats.corrupt <= _CORRUPT_LOGGED:
                log.warning("cache entry %s/%s is corrupt (%s); recomputing it%s", group,
                            key[:12], why, " (further ones are counted in job.json, "
                            "cache.corrupt)" if self.stats.corrupt == _CORRUPT_LOGGED else "")
            self._index.pop(group + "/" + key, None)
            return None
        return data, attrs

    def _segment(self, group: str, name: str):
        """The open Zarr array of a segment. Opening one reads and parses its metadata
        (~5 ms); a resumed or rerun job reads thousands of entries from a few hundred
        segments, so handles are kept (a bounded number: each is small)."""
        key = group + "/" + name
        arr = self._open.get(key)
        if arr is None:
            arr = self._root[group][name]
            if len(self._open) >= 1024:
                self._open.pop(next(iter(self._open)))
            self._open[key] = arr
        return arr

    def _rows(self, name: str) -> np.ndarray:
        """The decoded rows of an evals segment. A segment is one chunk (one round's
        evaluations), and a rerun reads its entries one by one: decoding the chunk
        once, not once per entry, made a rerun of the 260-search study many times
        faster. Kept in a small LRU of their own (bytes-capped)."""
        rows = self._decoded.get(name)
        if rows is None:
            rows = np.asarray(self._segment("evals", name)[...])
            self._decoded[name] = rows
            self._decoded_size += rows.nbytes
            while self._decoded_size > _DECODED_BYTES and len(self._decoded) > 1:
                _, old = self._decoded.popitem(last=False)
                self._decoded_size -= old.nbytes
        else:
            self._decoded.move_to_end(name)
        return rows

    def _put(self, group: str, key: str, data: np.ndarray, attrs: dict, *,
             digest: str | None = None) -> None:
        """``digest``: ``_digest(data)`` if the caller has it already."""
        data = np.ascontiguousarray(data)
        self._remember(group + "/" + key, (data, attrs))
        if self._root is not None:
            self._pending[group].append((key, data, digest))
            self.stats.writes += 1

    def _write_segment(self, group: str, name: str, items: list) -> list[dict]:
        node = self._root[group]
        if group == "children":
            stack = np.stack([d for _, d, _ in items])
            # One shard file per segment, one LZ4 chunk per state inside it: writing a
            # chunk file per state (mkdir, temp file, rename; Zstd) cost the driver
            # ~2.3 ms of CPU a state, this ~0.7 ms, and the workers' pinned cores are
            # the ones the driver's CPU is taken from. A read costs ~0.5 ms more (the
            # shard's index), and reads are ~5x fewer than writes (docs/engine.md).
            arr = node.create_array(name, shape=stack.shape, dtype=stack.dtype,
                                    chunks=(1, *stack.shape[1:]), shards=stack.shape,
                                    compressors=_children_codec(),
                                    config={"write_empty_chunks": True})
            arr[...] = stack
            spans = [(i, i + 1) for i in range(len(items))]
        else:
            rows = np.concatenate([d for _, d, _ in items]).reshape(-1, ROW)
            arr = node.create_array(name, shape=rows.shape, dtype=rows.dtype,
                                    chunks=(max(len(rows), 1), ROW))
            arr[...] = rows
            at, spans = 0, []
            for _, d, _ in items:
                spans.append((at, at + len(d)))
                at += len(d)
        return [{"k": group + "/" + k, "s": name, "a": a, "b": b,
                 "h": _digest(d) if h is None else h}
                for (k, d, h), (a, b) in zip(items, spans, strict=True)]

    def _remember(self, mk: str, value: tuple) -> None:
        if self._compress and mk.startswith("children/"):
            value = (_pack(value[0]), *value[1:])
        size = value[0].nbytes
        if mk in self._mem:
            self._mem_size -= self._mem[mk][0].nbytes
        self._mem[mk] = value
        self._mem.move_to_end(mk)
        self._mem_size += size
        while self._mem_size > self.memory_bytes and len(self._mem) > 1:
            # Full: from now on pile states are kept compressed. A job that fits never
            # pays for packing (~0.1 ms a state: 4–8 % of a 12-search job that fits, A/B).
            self._compress = True
            _, old = self._mem.popitem(last=False)
            self._mem_size -= old[0].nbytes


def _open_store(path: Path):
    """The root group of the state cache at ``path``, made if the folder is absent or
    empty. Any other folder is first read, never written: one that is not a cache, or
    is damaged, is refused as it is (:class:`models.errors.InputError`)."""
    import warnings

    import zarr

    with warnings.catch_warnings():
        # zarr warns, over several lines of stderr, about a folder in a store that is not
        # one of its nodes; the refusal below is the one line that matters
        warnings.simplefilter("ignore", UserWarning)
        if path.exists():
            _check_store(path)
        try:
            root = zarr.open_group(str(path), mode="a")
            # rewritten only when missing: jobs sharing a store open it concurrently
            if root.attrs.get("format") != CACHE_FORMAT:
                root.attrs["format"] = CACHE_FORMAT
            for g in ("evals", "children"):
                if g not in root:
                    root.create_group(g)
        except Exception as exc:  # a damaged store can fail in many ways
            raise _damaged(path, exc) from None
    return root


def _check_store(path: Path) -> None:
    """Refuse an existing ``path`` that is not an empty folder or a state cache, reading
    only. Stores written before the format attribute was checked can lack it; they are
    known by holding nothing but the cache's two groups."""
    import zarr
    from wlplan.models.errors import InputError

    def refuse(what: str):
        return InputError(f"{path} is not a wlplan state cache ({what}); use another --cache")

    if not path.is_dir():
        raise refuse("it is a file")
    names = sorted(e.name for e in path.iterdir())
    if not names:
        return
    if "zarr.json" not in names:
        shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
        hint = (f"; the cache of that results folder is {path / 'cache.zarr'}"
                if "job.json" in names and "cache.zarr" in names else "")
        raise refuse(f"a folder without zarr.json, holding {shown}{hint}")
    try:
        meta = json.loads((path / "zarr.json").read_bytes())
        kind = meta.get("node_type")
    except (OSError, ValueError, AttributeError) as exc:
        raise _damaged(path, exc) from None
    if kind == "array":
        raise InputError(f"{path} is a Zarr array, not a wlplan state cache; "
                         "use another --cache")
    try:
        root = zarr.open_group(str(path), mode="r")
        found = root.attrs.get("format")
        if found not in (None, CACHE_FORMAT):
            raise refuse(f"format {found!r}")
        members = dict(root.members())
    except InputError:
        raise
    except Exception as exc:  # a damaged store can fail in many ways
        raise _damaged(path, exc) from None
    if found is None and any(k not in ("evals", "children") for k in members):
        raise refuse(f"a Zarr group holding {', '.join(sorted(members))}")
    for g in ("evals", "children"):
        if g in members and not isinstance(members[g], zarr.Group):
            raise _damaged(path, TypeError(f"{g} is not a group"))


def _damaged(path: Path, exc: Exception):
    from wlplan.models.errors import InputError

    return InputError(f"state cache {path} is damaged ({type(exc).__name__}: {exc}); "
                      "move it aside or use another --cache")


def _read_index(path: Path) -> dict[str, dict]:
    """key → entry; a damaged line (cut short by an interrupted append, or junk) is skipped.

    Read as bytes and decoded line by line: a stray non-UTF-8 byte spoils its own line,
    not the whole index.
    """
    index, bad = {}, 0
    if path.exists():
        for line in path.read_bytes().splitlines():
            try:
                e = json.loads(line.decode("utf-8"))
                ok = (isinstance(e["k"], str) and isinstance(e["s"], str)
                      and e["s"].startswith("seg-") and e["s"][4:].isdigit())
            except (ValueError, KeyError, TypeError):  # UnicodeDecodeError is a ValueError
                ok = False
            if ok:
                index[e["k"]] = e
            else:
                bad += 1
    if bad:
        log.warning("skipping %d damaged line%s of %s", bad, "s" * (bad > 1), path)
    return index


def _digest(data: np.ndarray) -> str:
    """The checksum an entry is stored with: SHA-256 of its bytes, dtype and shape."""
    return _finish_digest(hashlib.sha256(np.ascontiguousarray(data)), data)


def _finish_digest(base, data: np.ndarray) -> str:
    """:func:`_digest` from ``base``, a SHA-256 already fed ``data``'s bytes (consumed)."""
    base.update(repr((data.dtype.str, data.shape)).encode())
    return base.hexdigest()


def disk_usage(path: Path) -> int:
    """Bytes under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def unindexed_segments(path: Path) -> list[Path]:
    """Segment folders no index line points to: left by a run killed while writing
    them, never read, only taking space."""
    path = Path(path)
    used = {e["s"] for e in _read_index(path / "index.jsonl").values()}
    return [e for g in ("evals", "children") if (path / g).is_dir()
            for e in sorted((path / g).iterdir()) if e.is_dir() and e.name not in used]


def prune(path: Path, max_bytes: int) -> tuple[int, int]:
    """Delete unindexed segments, then the oldest ones, until the store holds at most
    ``max_bytes``.

    Returns (segments removed, bytes now used). Run it while no job writes to the store
    (a job's unindexed segment may be one it is writing); the index is rewritten
    under the store's lock, so a job's index append is not lost.
    """
    path = Path(path)
    with _locked(path):
        index = _read_index(path / "index.jsonl")
        used_names = {e["s"] for e in index.values()}
        segs = [e for g in ("evals", "children") if (path / g).is_dir()
                for e in (path / g).iterdir() if e.is_dir()]
        # garbage first, then oldest first (names count up)
        segs.sort(key=lambda e: (e.name in used_names, e.name))
        used = disk_usage(path)
        removed, gone = 0, set()
        for seg in segs:
            if used <= max_bytes:
                break
            used -= disk_usage(seg)
            shutil.rmtree(seg, ignore_errors=True)
            gone.add(seg.name)
            removed += 1
        if gone:
            index = {k: e for k, e in index.items() if e["s"] not in gone}
            write_text(path / "index.jsonl", "".join(json.dumps(e) + "\n"
                                                     for e in index.values()))
    return removed, disk_usage(path)


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive lock on the store (``flock`` on ``path/.lock``) for index writes:
    jobs sharing a ``--cache`` append whole lines in turn, and prune's rewrite of the
    index does not drop a concurrent append."""
    import fcntl

    with open(Path(path) / ".lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
