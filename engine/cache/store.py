"""The state cache on disk: a Zarr store of segments, an index of entries, a lock.

The entries of whole rounds are written together as one *segment* per kind (a Zarr
array of one Blosc-LZ4 chunk: a round's candidate rows, or the boxes its children's
loadings changed, end to end); then one line per entry (key, segment, span, a child's
box placement, checksum) is appended to ``index.jsonl`` and fsynced. A segment whose
write was interrupted is never indexed, so never read; a read that fails or does not
match its checksum is logged, counted and treated as a miss, never used. Jobs may
share a store: a segment's name is taken by creating its folder, and index appends
and :func:`prune` hold an ``flock``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
from collections import OrderedDict
from pathlib import Path

import numpy as np
from wlplan.engine.cache.codec import single_threaded_blosc, store_codec
from wlplan.engine.cache.keys import CACHE_FORMAT, checksum
from wlplan.models.atomic import write_text
from wlplan.models.candidates import ROW
from wlplan.models.errors import InputError

log = logging.getLogger(__name__)

GROUPS = ("evals", "children")  # candidate rows; pile states (Φ expansions' children)
CORRUPT_LOGGED = 5  # corrupt entries named in the log; the rest are only counted
_DECODED_BYTES = 64 << 20  # decoded segments kept for reads (SegmentStore._decoded_segment)
_OPEN_SEGMENTS = 1024  # open segment handles kept (SegmentStore._segment)


class SegmentStore:
    """The store at ``path``: made if absent or empty, refused untouched if it is not a
    state cache or is damaged (:class:`models.errors.InputError`). ``stats``: the
    CacheStats whose ``corrupt`` it counts."""

    def __init__(self, path: Path, stats):
        self.path, self.stats = Path(path), stats
        single_threaded_blosc()
        # Read and check everything before writing anything: a folder that is not a cache
        # (someone's pile store, a results folder) or is damaged is refused untouched.
        self._root = _open_store(self.path)
        self.index = read_index(self.path / "index.jsonl")  # "group/key" -> entry
        self._next = 1 + max((int(e["s"][4:]) for e in self.index.values()), default=0)
        self._open: dict[str, object] = {}  # "group/segment" -> open Zarr array
        self._decoded: OrderedDict[str, np.ndarray] = OrderedDict()  # segment -> rows
        self._decoded_size = 0

    def __contains__(self, mk: str) -> bool:
        return mk in self.index

    def reserve(self, group: str) -> str:
        """A new segment name, taken by creating its folder: another process sharing the
        store (``--cache`` across jobs) can never get the same one, and an unindexed
        folder a killed run left behind is skipped, never overwritten."""
        while True:
            name = f"seg-{self._next:06d}"
            self._next += 1
            try:
                os.mkdir(self.path / group / name)
                return name
            except FileExistsError:
                continue

    def write(self, jobs: list) -> None:
        """Write segments ``[(group, name, [(key, data, checksum or None), ...]), ...]``,
        then index their entries in one locked, fsynced append."""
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
            self.index[e["k"]] = e

    def read(self, group: str, key: str):
        """(data, attrs) of an indexed entry, or None if it is damaged (logged, counted,
        dropped from the index).

        Candidate rows are checked here against their checksum. A child is its box,
        with attrs ``at`` (where the box goes) and ``h`` (the whole child's checksum):
        it can only be checked once set into its parent, which the caller holds
        (``StateCache.get_child``, which calls :meth:`reject` on a mismatch).
        """
        entry = self.index[group + "/" + key]
        try:
            flat = self._decoded_segment(group, entry["s"])[entry["a"] : entry["b"]]
            if group == "children":
                r0, c0, h, w = entry["r"]
                return flat.reshape(h, w), {"at": (r0, c0), "h": entry["h"]}
            data = flat.reshape(-1, ROW)
            ok = entry["h"] == checksum(data)
            why = "checksum mismatch"
        except Exception as exc:  # a damaged entry can fail in many ways; none is usable
            ok, data, why = False, None, repr(exc)
        if ok:
            return data, {}
        self.reject(group, key, why)
        return None

    def reject(self, group: str, key: str, why: str) -> None:
        """A damaged entry: counted, named in the log (the first few), dropped from the
        index (so recomputed, and overwritten by the next write of its key)."""
        self.stats.corrupt += 1
        # a damaged segment spoils hundreds of entries: name a few, count them all
        if self.stats.corrupt <= CORRUPT_LOGGED:
            log.warning("cache entry %s/%s is corrupt (%s); recomputing it%s", group,
                        key[:12], why, " (further ones are counted in job.json, "
                        "cache.corrupt)" if self.stats.corrupt == CORRUPT_LOGGED else "")
        self.index.pop(group + "/" + key, None)

    def _segment(self, group: str, name: str):
        """The open Zarr array of a segment. Opening one reads and parses its metadata
        (~5 ms); a resumed or rerun job reads thousands of entries from a few hundred
        segments, so handles are kept (a bounded number: each is small)."""
        key = group + "/" + name
        arr = self._open.get(key)
        if arr is None:
            arr = self._root[group][name]
            if len(self._open) >= _OPEN_SEGMENTS:
                self._open.pop(next(iter(self._open)))
            self._open[key] = arr
        return arr

    def _decoded_segment(self, group: str, name: str) -> np.ndarray:
        """A segment's decoded array. A segment is one chunk (one round's entries), and a
        rerun reads its entries one by one: the chunk is decoded once, not once per
        entry, and kept in a small LRU of its own (bytes-capped)."""
        mk = group + "/" + name
        flat = self._decoded.get(mk)
        if flat is None:
            flat = np.asarray(self._segment(group, name)[...])
            self._decoded[mk] = flat
            self._decoded_size += flat.nbytes
            while self._decoded_size > _DECODED_BYTES and len(self._decoded) > 1:
                _, old = self._decoded.popitem(last=False)
                self._decoded_size -= old.nbytes
        else:
            self._decoded.move_to_end(mk)
        return flat

    def _write_segment(self, group: str, name: str, items: list) -> list[dict]:
        """One segment of ``items`` [(key, data, attrs)]: their data flattened end to end
        into one Blosc-LZ4 chunk; an index entry per item (its span, a child's box
        placement ``r`` = [r0, c0, h, w], the checksum ``h``)."""
        flat = np.concatenate([d.ravel() for _, d, _ in items])
        # One chunk per segment: a child is the box its loading changed (~1/20 of a map),
        # so a round's children are a few hundred kB, and a chunk (or a shard file) per
        # entry would cost more in Zarr's per-chunk work than the data itself.
        arr = self._root[group].create_array(name, shape=flat.shape, dtype=flat.dtype,
                                             chunks=(max(len(flat), 1),),
                                             compressors=store_codec())
        arr[...] = flat
        out, at = [], 0
        for k, d, attrs in items:
            e = {"k": group + "/" + k, "s": name, "a": at, "b": at + d.size}
            if group == "children":
                e["r"] = [*attrs["at"], *d.shape]
                e["h"] = attrs["h"]
            else:
                e["h"] = checksum(d)
            at += d.size
            out.append(e)
        return out


def _open_store(path: Path):
    """The root group of the state cache at ``path``, made if the folder is absent or
    empty. Any other folder is first read, never written: one that is not a cache, or
    is damaged, is refused as it is."""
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
            for g in GROUPS:
                if g not in root:
                    root.create_group(g)
        except Exception as exc:  # a damaged store can fail in many ways
            raise _damaged(path, exc) from None
    return root


def _check_store(path: Path) -> None:
    """Refuse an existing ``path`` that is not an empty folder or a state cache, reading
    only. A store that another job is creating this moment has no format attribute
    yet; it is known by holding nothing but the cache's two groups."""
    import zarr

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
        if isinstance(found, str) and found.startswith("wlplan-cache-") and found != CACHE_FORMAT:
            raise InputError(f"{path} is a state cache of another wlplan version (format "
                             f"{found!r}, this one reads {CACHE_FORMAT!r}); delete it, or use "
                             "another --cache (a results folder's other files are kept)")
        if found not in (None, CACHE_FORMAT):
            raise refuse(f"format {found!r}")
        members = dict(root.members())
    except InputError:
        raise
    except Exception as exc:  # a damaged store can fail in many ways
        raise _damaged(path, exc) from None
    if found is None and any(k not in GROUPS for k in members):
        raise refuse(f"a Zarr group holding {', '.join(sorted(members))}")
    for g in GROUPS:
        if g in members and not isinstance(members[g], zarr.Group):
            raise _damaged(path, TypeError(f"{g} is not a group"))


def _damaged(path: Path, exc: Exception) -> InputError:
    return InputError(f"state cache {path} is damaged ({type(exc).__name__}: {exc}); "
                      "move it aside or use another --cache")


def read_index(path: Path) -> dict[str, dict]:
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


def disk_usage(path: Path) -> int:
    """Bytes under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def unindexed_segments(path: Path) -> list[Path]:
    """Segment folders no index line points to: left by a run killed while writing
    them, never read, only taking space."""
    path = Path(path)
    used = {e["s"] for e in read_index(path / "index.jsonl").values()}
    return [e for g in GROUPS if (path / g).is_dir()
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
        index = read_index(path / "index.jsonl")
        used_names = {e["s"] for e in index.values()}
        segs = [e for g in GROUPS if (path / g).is_dir()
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
