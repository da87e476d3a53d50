"""Content-addressed cache of evaluations and Φ expansions: in memory (LRU) and in Zarr.

Keys are SHA-256 digests of everything an answer depends on: the pile state's
bytes, the world model's identity, the V-turn table's hash and the search
settings (for evaluations), or the state, pose and action (for expansions).
So shared subtrees, a chosen child's rollout reused next cycle, transposed
action orders and whole depth sweeps all land on the same entries.

On disk every entry is one small Zarr array whose attributes hold the SHA-256
of its bytes; a read that fails or does not match is reported and treated as a
miss (the caller recomputes and overwrites), never used.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.search import Candidates, Settings

log = logging.getLogger(__name__)

CACHE_FORMAT = "wlplan-cache-1"


def state_hash(hf) -> str:
    """Content hash of a pile state: its heights' bytes, shape, origin and cell size."""
    h = hashlib.sha256(hf.z.tobytes())
    h.update(repr((hf.z.shape, hf.origin, hf.cell)).encode())
    return h.hexdigest()


def eval_key(state: str, model_id: str, vturn_id: str, settings: Settings) -> str:
    text = repr((CACHE_FORMAT, "eval", state, model_id, vturn_id, settings))
    return hashlib.sha256(text.encode()).hexdigest()


def expand_key(state: str, model_id: str, pose: np.ndarray, a_load: np.ndarray) -> str:
    h = hashlib.sha256(repr((CACHE_FORMAT, "expand", state, model_id)).encode())
    h.update(np.asarray(pose, np.float64).tobytes())
    h.update(np.asarray(a_load, np.float64).tobytes())
    return h.hexdigest()


def pack(c: Candidates) -> np.ndarray:
    """Candidates as one [I, 14] float64 array: pose, a_load, load M/T/W, V-turn t1 w1 t2 w2."""
    return np.concatenate([c.poses, c.a_load, c.load, c.vturn], axis=1).astype(np.float64)


def unpack(a: np.ndarray) -> Candidates:
    a = np.asarray(a, np.float64).reshape(-1, 14)
    return Candidates(a[:, 0:3].copy(), a[:, 3:7].copy(), a[:, 7:10].copy(), a[:, 10:14].copy())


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
    """Two-level cache: an LRU dict capped in bytes, over an optional Zarr store."""

    def __init__(self, path: Path | None = None, *, memory_bytes: int = 512 << 20,
                 disk_bytes: int | None = None):
        self.path = None if path is None else Path(path)
        self.memory_bytes, self.disk_bytes = memory_bytes, disk_bytes
        self._mem: OrderedDict[str, tuple] = OrderedDict()
        self._mem_size = 0
        self.stats = CacheStats()
        self._root = None
        if self.path is not None:
            import zarr

            self._root = zarr.open_group(str(self.path), mode="a")
            self._root.attrs["format"] = CACHE_FORMAT
            for g in ("evals", "children"):
                if g not in self._root:
                    self._root.create_group(g)

    # --- public face --------------------------------------------------------------------

    def get_eval(self, key: str) -> Candidates | None:
        hit = self._get("evals", key)
        return None if hit is None else unpack(hit[0])

    def put_eval(self, key: str, c: Candidates) -> None:
        self._put("evals", key, pack(c), {})

    def get_child(self, key: str, like) -> object | None:
        """The cached child heightfield (on the grid of ``like``), or None."""
        hit = self._get("children", key)
        if hit is None:
            return None
        z, attrs = hit
        from models.heightfield import Heightfield

        return Heightfield(z, tuple(attrs.get("origin", like.origin)),
                           attrs.get("cell", like.cell))

    def put_child(self, key: str, hf) -> None:
        self._put("children", key, hf.z, {"origin": list(hf.origin), "cell": hf.cell})

    def __len__(self) -> int:
        return len(self._mem)

    # --- mechanics ----------------------------------------------------------------------

    def _get(self, group: str, key: str):
        mk = group + "/" + key
        if mk in self._mem:
            self._mem.move_to_end(mk)
            self.stats.hits_memory += 1
            return self._mem[mk]
        if self._root is not None:
            got = self._read(group, key)
            if got is not None:
                self.stats.hits_disk += 1
                self._remember(mk, got)
                return got
        self.stats.misses += 1
        return None

    def _read(self, group: str, key: str):
        try:
            node = self._root[group]
            if key not in node:
                return None
            arr = node[key]
            data = np.asarray(arr[...])
            attrs = dict(arr.attrs)
            ok = attrs.get("sha256") == _digest(data)
        except Exception as exc:  # a damaged entry can fail in many ways; none is usable
            ok, data, attrs = False, None, {"error": repr(exc)}
        if not ok:
            self.stats.corrupt += 1
            log.warning("cache entry %s/%s is corrupt (%s); recomputing it", group, key[:12],
                        attrs.get("error", "checksum mismatch"))
            return None
        return data, attrs

    def _put(self, group: str, key: str, data: np.ndarray, attrs: dict) -> None:
        data = np.ascontiguousarray(data)
        self._remember(group + "/" + key, (data, attrs))
        if self._root is None:
            return
        node = self._root[group]
        arr = node.create_array(key, shape=data.shape, dtype=data.dtype, chunks=data.shape,
                                overwrite=True)
        arr[...] = data
        # Checksum written last: an entry interrupted mid-write fails its check on read.
        arr.attrs.update({**attrs, "sha256": _digest(data), "written": time.time()})
        self.stats.writes += 1

    def _remember(self, mk: str, value: tuple) -> None:
        size = value[0].nbytes
        if mk in self._mem:
            self._mem_size -= self._mem[mk][0].nbytes
        self._mem[mk] = value
        self._mem.move_to_end(mk)
        self._mem_size += size
        while self._mem_size > self.memory_bytes and len(self._mem) > 1:
            _, old = self._mem.popitem(last=False)
            self._mem_size -= old[0].nbytes


def _digest(data: np.ndarray) -> str:
    h = hashlib.sha256(np.ascontiguousarray(data).tobytes())
    h.update(repr((data.dtype.str, data.shape)).encode())
    return h.hexdigest()


def disk_usage(path: Path) -> int:
    """Bytes under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def prune(path: Path, max_bytes: int) -> tuple[int, int]:
    """Delete the oldest entries until the store holds at most ``max_bytes``.

    Returns (entries removed, bytes now used). Safe while no job writes to it.
    """
    path = Path(path)
    entries = []
    for group in ("evals", "children"):
        g = path / group
        if g.is_dir():
            for e in g.iterdir():
                if e.is_dir():
                    size = sum(f.stat().st_size for f in e.rglob("*") if f.is_file())
                    entries.append((os.path.getmtime(e), size, e))
    used = sum(s for _, s, _ in entries)
    removed = 0
    for _, size, e in sorted(entries):
        if used <= max_bytes:
            break
        shutil.rmtree(e, ignore_errors=True)
        used -= size
        removed += 1
    return removed, used
