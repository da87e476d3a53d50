"""Training data for the world model: random loadings from the reference simulator (§4.1).

Each *pile episode* starts from a seeded reference pile and runs a chain of
random loadings (pose drawn from ``listup``, ``a_load`` uniform on ``[0,1]^4``);
every loading of the chain is one sample, so the model sees fresh faces (step 0)
as well as faces already dug out by up to ``n - 1`` earlier loadings.

:func:`sample_episode` is pure (seeds in, arrays out). :func:`generate` is the
edge: it runs episodes in worker processes on all cores and writes each into its
own chunk of a Zarr store, then ticks the episode off in a ``done`` array, so a
rerun after an interruption only computes the episodes not yet ticked off.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from wlplan.models.errors import InputError
from wlplan.models.listup import listup
from wlplan.models.pile import reference_pile
from wlplan.models.simulator import simulate
from wlplan.models.window import PHI_WINDOW, PSI_WINDOW, cutout

LOADINGS_PER_PILE = 31  # samples per episode: piles changed by 0–30 earlier loadings
FIRST_TRAIN_PILE = 100  # training piles are seeds 100, 101, ...; 0–9 stay unseen
POSE_JITTER = (0.15, math.radians(5.0))  # m, rad: uniform ± around a listup pose
MAX_WORKERS_PER_CPU = 4  # more processes than this only cost memory and PIDs

# name: (per-sample shape, dtype). Windows in metres; pose (x m, y m, θ rad).
FIELDS = {
    "h_phi": ((PHI_WINDOW.n, PHI_WINDOW.n), "float32"),  # Φ input window, before
    "h_phi_after": ((PHI_WINDOW.n, PHI_WINDOW.n), "float32"),  # same window, after
    "h_psi": ((PSI_WINDOW.n, PSI_WINDOW.n), "float32"),  # ψ input window, before
    "a_load": ((4,), "float32"),  # controller parameters in [0, 1]
    "mtw": ((3,), "float64"),  # M kg, T s, W J
    "pose": ((3,), "float64"),
    "pile": ((), "int64"),  # pile seed: the unit of the train/val/test split
    "step": ((), "int64"),  # earlier loadings on this pile
}


@dataclass(frozen=True)
class DatasetSpec:
    """What a store holds; saved in its attributes so a resume can check it."""

    samples: int  # total loadings
    seed: int  # seeds the poses and actions of every episode
    first_pile: int = FIRST_TRAIN_PILE  # pile seed of episode 0
    per_pile: int = LOADINGS_PER_PILE  # loadings per episode (= Zarr chunk length)

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise InputError(f"samples must be at least 1, got {self.samples}")
        if self.per_pile < 1:
            raise InputError(f"loadings per pile must be at least 1, got {self.per_pile}")
        if self.seed < 0 or self.first_pile < 0:
            raise InputError("seeds must be non-negative")

    @property
    def episodes(self) -> int:
        return -(-self.samples // self.per_pile)

    def rows(self, e: int) -> tuple[int, int]:
        """Sample rows [start, stop) of episode ``e``."""
        return e * self.per_pile, min((e + 1) * self.per_pile, self.samples)


def random_loadings(pile_seed: int, *, rng_seed: int, n: int, jitter: bool = True):
    """Yield ``n`` chained random loadings ``(pile before, pose [3], a_load [4], result)``.

    Deterministic for (pile_seed, rng_seed, n). Poses are ``listup`` candidates in
    the dig region, jittered by ±POSE_JITTER so the model does not depend on the
    exact edge detection; should the dig region run out of edge, the whole edge
    is used. Each loading starts from the pile the previous one left.
    """
    rng = np.random.default_rng([rng_seed, pile_seed])
    hf = reference_pile(pile_seed)
    for _ in range(n):
        poses = listup(hf)
        if len(poses) == 0:
            poses = listup(hf, region=None)
        pose = poses[rng.integers(len(poses))].copy()
        if jitter:
            pose[:2] += rng.uniform(-POSE_JITTER[0], POSE_JITTER[0], 2)
            pose[2] += rng.uniform(-POSE_JITTER[1], POSE_JITTER[1])
        a = rng.uniform(0.0, 1.0, 4)
        r = simulate(hf, pose, a)
        yield hf, pose, a, r
        hf = r.heightfield


def sample_episode(pile_seed: int, *, rng_seed: int, n: int, jitter: bool = True) -> dict:
    """The :func:`random_loadings` of one pile as sample arrays [n, ...] per FIELDS."""
    out = {k: np.zeros((n, *shape), dtype) for k, (shape, dtype) in FIELDS.items()}
    loadings = random_loadings(pile_seed, rng_seed=rng_seed, n=n, jitter=jitter)
    for k, (hf, pose, a, r) in enumerate(loadings):
        out["h_phi"][k] = cutout(hf, pose, PHI_WINDOW)
        out["h_phi_after"][k] = cutout(r.heightfield, pose, PHI_WINDOW)
        out["h_psi"][k] = cutout(hf, pose, PSI_WINDOW)
        out["a_load"][k] = a
        out["mtw"][k] = (r.mass, r.time, r.work)
        out["pose"][k] = pose
        out["pile"][k] = pile_seed
        out["step"][k] = k
    return out


def _episode(spec: DatasetSpec, e: int) -> tuple[int, dict]:
    a, b = spec.rows(e)
    return e, sample_episode(spec.first_pile + e, rng_seed=spec.seed, n=b - a)


def _one_line(exc: Exception) -> str:
    """``Type: message`` of ``exc`` on one line, cut to 200 characters, for an InputError."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:200]


def _read(arr, path: Path, name: str) -> np.ndarray:
    """All of array ``name``; codec or I/O failures become an InputError naming it."""
    try:
        return np.asarray(arr[...])
    except Exception as exc:  # a cut or garbled chunk: Zstd/codec RuntimeError, OSError, ...
        raise InputError(f"{path}: field {name} cannot be read ({_one_line(exc)})") from None


def _check_arrays(g, path: Path, *, per_pile=None) -> int:
    """Check every FIELDS array and ``done`` against FIELDS; returns the sample count N.

    Shapes [N, *shape] with one N for all, dtypes as in FIELDS, ``done`` bool
    [ceil(N / per_pile)] and, with ``per_pile`` given, chunks of one episode.
    """
    import zarr

    arrays, missing = {}, []
    for name in (*FIELDS, "done"):
        try:
            arrays[name] = g[name]
        except KeyError:
            missing.append(name)
        except Exception as exc:  # broken zarr.json of the array
            raise InputError(f"{path}: field {name} cannot be read ({_one_line(exc)})") from None
    if missing:
        raise InputError(f"{path} is not a wlplan dataset (no {', '.join(missing)}); make one "
                         "with `wlplan dataset`")
    n = None
    for name, (shape, dtype) in FIELDS.items():
        arr = arrays[name]
        if not isinstance(arr, zarr.Array):
            raise InputError(f"{path}: field {name} is not an array")
        if n is None:
            n = arr.shape[0] if arr.ndim else None
        want = (n, *shape)
        if arr.shape != want or np.dtype(arr.dtype) != np.dtype(dtype):
            raise InputError(f"{path}: field {name} is {arr.dtype} {list(arr.shape)}, expected "
                             f"{dtype} {list(want)}")
        if per_pile is not None and arr.chunks != (per_pile, *shape):
            raise InputError(f"{path}: field {name} has chunks {list(arr.chunks)}, expected "
                             f"{[per_pile, *shape]}")
    done = arrays["done"]
    if per_pile is None:
        per_pile = g.attrs.get("per_pile")
    episodes = -(-n // per_pile) if isinstance(per_pile, int) and per_pile >= 1 else None
    if (not isinstance(done, zarr.Array) or done.ndim != 1 or done.dtype != np.bool_
            or (episodes is not None and done.shape != (episodes,))):
        raise InputError(f"{path}: field done is not a bool array of one entry per pile")
    return n


def _open_store(path: Path, spec: DatasetSpec):
    """The store at ``path`` and its ``done`` [episodes], created for ``spec`` or resumed.

    A new store is built in a sibling temp folder and renamed into place, so an
    existing path is never written into unless it already is a wlplan dataset of
    this ``spec`` (an empty folder counts as new). On resume, the arrays are
    checked against FIELDS, and a ticked-off episode with a chunk missing from
    any array is unticked, to be recomputed (the data are seeded, so that
    restores exactly what was lost).
    """
    want = {"samples": spec.samples, "seed": spec.seed, "first_pile": spec.first_pile,
            "per_pile": spec.per_pile}
    if path.is_dir() and not any(path.iterdir()):
        return _create_store(path, spec, want), np.zeros(spec.episodes, bool)
    if path.exists() or path.is_symlink():
        return _resume_store(path, spec, want)
    for p in path.parents:
        if p.exists():
            if not p.is_dir():
                raise InputError(f"cannot create dataset {path}: {p} exists and is not a folder")
            break
    return _create_store(path, spec, want), np.zeros(spec.episodes, bool)


def _create_store(path: Path, spec: DatasetSpec, want: dict):
    import shutil

    import zarr

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        g = zarr.open_group(str(tmp), mode="w")
        for name, (shape, dtype) in FIELDS.items():
            g.create_array(name, shape=(spec.samples, *shape), chunks=(spec.per_pile, *shape),
                           dtype=dtype, fill_value=0)
        g.create_array("done", shape=(spec.episodes,), chunks=(1,), dtype="bool",
                       fill_value=False)
        g.attrs.update(want)
        os.replace(tmp, path)  # over an empty folder, too
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(f"cannot create dataset {path}: {exc.strerror or exc}") from None
    return zarr.open_group(str(path), mode="r+")


def _resume_store(path: Path, spec: DatasetSpec, want: dict):
    import tempfile

    import zarr
    from zarr.errors import ContainsArrayError, GroupNotFoundError

    foreign = InputError(f"{path} exists and is not a wlplan dataset; choose another --out")
    try:
        g = zarr.open_group(str(path), mode="r")  # "r": nothing is written into a foreign path
        have = {k: g.attrs.get(k) for k in want}
    except (GroupNotFoundError, ContainsArrayError, NotADirectoryError):
        raise foreign from None
    except Exception as exc:  # broken zarr.json, unreadable folder
        raise InputError(f"{path}: cannot read the Zarr store ({_one_line(exc)})") from None
    if None in have.values():
        raise foreign
    if have != want:
        raise InputError(f"{path} holds a different dataset {have}; asked for {want}")
    _check_arrays(g, path, per_pile=spec.per_pile)
    done = _read(g["done"], path, "done").astype(bool)
    for e in np.flatnonzero(done):
        for name, (shape, _) in FIELDS.items():
            key = g[name].metadata.encode_chunk_key((int(e), *(0,) * len(shape)))
            if not (path / name / key).is_file():
                done[e] = False
    try:  # the first chunk write would be the first to find out
        os.rmdir(tempfile.mkdtemp(dir=path, prefix=".write-probe-"))
        return zarr.open_group(str(path), mode="r+"), done
    except OSError as exc:
        raise InputError(f"cannot write to dataset {path}: {exc.strerror or exc}") from None


def generate(path, spec: DatasetSpec, *, workers: int | None = None,
             progress: bool = True) -> int:
    """Fill the Zarr store at ``path`` with ``spec``'s loadings; returns episodes computed now.

    Episodes already ticked off in ``done`` are skipped, so an interrupted run
    resumes where it stopped. An episode's rows are exactly one chunk per array,
    written before its tick, so a half-written episode is simply recomputed.
    """
    from tqdm import tqdm

    limit = MAX_WORKERS_PER_CPU * (os.cpu_count() or 1)
    if workers is not None and not 1 <= workers <= limit:
        raise InputError(f"workers must be in 1..{limit} ({MAX_WORKERS_PER_CPU} per CPU), "
                         f"got {workers}")
    g, done = _open_store(Path(path), spec)
    todo = [e for e in range(spec.episodes) if not done[e]]
    if not todo:
        return 0
    # a process pool starts all its workers up front, whether or not there is work for them
    workers = min(workers or os.cpu_count() or 1, len(todo))
    left = sum(b - a for a, b in map(spec.rows, todo))
    bar = tqdm(total=spec.samples, initial=spec.samples - left, unit="loading",
               disable=not progress)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_episode, spec, e) for e in todo]
        for fut in as_completed(futures):
            e, data = fut.result()
            a, b = spec.rows(e)
            for name in FIELDS:
                # an all-zero chunk (step 0 of one-loading piles, say) is stored too, so
                # that a missing chunk always means lost data
                g[name].with_config({"write_empty_chunks": True})[a:b] = data[name]
            g["done"][e] = True
            bar.update(b - a)
    bar.close()
    return len(todo)


def load(path) -> dict:
    """Every field of a complete store as in-memory arrays [N, ...], checked against FIELDS.

    Refused with an InputError naming the store and field: a missing or
    misshapen array, a missing chunk (Zarr would read it back as zeros), a chunk
    that cannot be decoded, and NaN or inf in a float field.
    """
    import zarr

    path = Path(path)
    if not path.exists():
        raise InputError(f"dataset not found: {path}")
    try:
        g = zarr.open_group(str(path), mode="r")
        g.attrs.get("per_pile")
    except Exception as exc:  # not a Zarr group, or a damaged one
        raise InputError(f"{path} is not a readable Zarr store ({_one_line(exc)})") from None
    _check_arrays(g, path)
    done = _read(g["done"], path, "done")
    if not done.all():
        raise InputError(f"{path} is incomplete ({int(done.sum())}/{done.size} piles); "
                         "rerun `wlplan dataset` with the same arguments to finish it")
    out = {}
    for name, (_, dtype) in FIELDS.items():
        arr = g[name]
        if arr.nchunks_initialized != arr.nchunks:
            raise InputError(f"{path}: field {name} is missing "
                             f"{arr.nchunks - arr.nchunks_initialized} of {arr.nchunks} chunks; "
                             "rerun `wlplan dataset` with the same arguments to recompute them")
        out[name] = _read(arr, path, name)
        if np.dtype(dtype).kind == "f" and not np.isfinite(out[name]).all():
            bad = ~np.isfinite(out[name]).reshape(len(out[name]), -1).all(axis=1)
            raise InputError(f"{path}: field {name} holds NaN or inf in {int(bad.sum())} "
                             f"samples (first: row {int(np.argmax(bad))})")
    return out
