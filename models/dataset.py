"""Training data for the world model: loadings from the reference simulator (§4.1).

Each *pile episode* starts from a seeded reference pile and runs a chain of
``chain`` random loadings (pose drawn from ``listup`` and jittered, ``a_load``
uniform on ``[0,1]^4``), each from the pile the previous one left. At
``poses`` of the chain's steps (always the first, the fresh face, and others up
to ``chain − 1`` earlier loadings deep) the pose is loaded with several actions
from the same pile: the initial guess, two near it and the rest uniform. So ψ
sees what the action does with the face held fixed, and Φ sees fresh and dug
faces. Samples of one pose share (pile, step).

:func:`sample_episode` is pure (seeds in, arrays out). :func:`generate` is the
edge: it runs episodes in worker processes on all cores and writes each into its
own chunk of a Zarr store, then ticks the episode off in a ``done`` array, so a
rerun after an interruption only computes the episodes not yet ticked off. The
store records the simulator's version and the windows' sizes and placements;
:func:`load` refuses a store that differs in either.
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
from wlplan.models.simulator import A_LOAD_INITIAL, SIM_VERSION, simulate
from wlplan.models.window import PHI_WINDOW, PSI_WINDOW, cutout, windows_record

CHAIN = 30  # loadings per pile episode: poses on faces dug by 0–29 earlier loadings
ACTIONS_PER_POSE = 5  # initial guess, two within ±NEAR of it, the rest uniform
SAMPLES_PER_PILE = 50  # 10 poses × 5 actions
NEAR = 0.15  # a-units, half-width of the box of actions near the initial guess
FIRST_TRAIN_PILE = 100  # training piles are seeds 100, 101, ...; 0–99 stay unseen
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
    "step": ((), "int64"),  # earlier loadings on this pile; (pile, step) is one pose
}


@dataclass(frozen=True)
class DatasetSpec:
    """What a store holds; saved in its attributes so a resume can check it."""

    samples: int  # total loadings
    seed: int  # seeds the poses and actions of every episode
    first_pile: int = FIRST_TRAIN_PILE  # pile seed of episode 0
    per_pile: int = SAMPLES_PER_PILE  # samples per episode (= Zarr chunk length)
    actions: int = ACTIONS_PER_POSE  # actions loaded at each sampled pose
    chain: int = CHAIN  # loadings in an episode's chain

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise InputError(f"samples must be at least 1, got {self.samples}")
        if self.per_pile < 1:
            raise InputError(f"samples per pile must be at least 1, got {self.per_pile}")
        if self.actions < 1:
            raise InputError(f"actions per pose must be at least 1, got {self.actions}")
        if self.poses > self.chain:
            raise InputError(f"{self.per_pile} samples per pile at {self.actions} actions "
                             f"per pose need {self.poses} poses, more than the chain's "
                             f"{self.chain} loadings")
        if self.seed < 0 or self.first_pile < 0:
            raise InputError("seeds must be non-negative")

    @property
    def poses(self) -> int:
        """Sampled poses per episode."""
        return -(-self.per_pile // self.actions)

    @property
    def episodes(self) -> int:
        return -(-self.samples // self.per_pile)

    def rows(self, e: int) -> tuple[int, int]:
        """Sample rows [start, stop) of episode ``e``."""
        return e * self.per_pile, min((e + 1) * self.per_pile, self.samples)

    def attrs(self) -> dict:
        """The store attributes that identify this dataset."""
        return {"samples": self.samples, "seed": self.seed, "first_pile": self.first_pile,
                "per_pile": self.per_pile, "actions": self.actions, "chain": self.chain,
                "simulator": SIM_VERSION, "windows": windows_record()}


def pose_actions(rng: np.random.Generator, n: int) -> np.ndarray:
    """[n, 4] actions for one pose: the initial guess, two within ±NEAR of it, then uniform."""
    a0 = np.asarray(A_LOAD_INITIAL, dtype=np.float64)
    out = [a0]
    for k in range(1, n):
        if k < 3:
            out.append(np.clip(a0 + rng.uniform(-NEAR, NEAR, 4), 0.0, 1.0))
        else:
            out.append(rng.uniform(0.0, 1.0, 4))
    return np.array(out[:n])


def random_poses(pile_seed: int, *, rng_seed: int, chain: int, poses: int, actions: int,
                 jitter: bool = True):
    """Yield ``(step, pile, pose [3], actions [A, 4], results [A])`` at ``poses`` of a chain.

    Deterministic for its arguments. The chain's ``chain`` loadings each start from
    the pile the previous one left, at a jittered ``listup`` candidate with a
    uniform random action; the sampled steps are the first (a fresh face) and
    ``poses − 1`` others drawn without replacement. Should the dig region run out
    of edge, the whole edge is used.
    """
    rng = np.random.default_rng([rng_seed, pile_seed])
    sampled = set([0, *(1 + rng.choice(chain - 1, size=poses - 1, replace=False))]
                  if poses > 1 else [0])
    hf = reference_pile(pile_seed)
    for step in range(chain):
        cands = listup(hf)
        if len(cands) == 0:
            cands = listup(hf, region=None)
        pose = cands[rng.integers(len(cands))].copy()
        if jitter:
            pose[:2] += rng.uniform(-POSE_JITTER[0], POSE_JITTER[0], 2)
            pose[2] += rng.uniform(-POSE_JITTER[1], POSE_JITTER[1])
        advance = rng.uniform(0.0, 1.0, 4)
        if step in sampled:
            acts = pose_actions(rng, actions)
            results = [simulate(hf, pose, a) for a in acts]
            yield step, hf, pose, acts, results
        if step == max(sampled):
            return
        hf = simulate(hf, pose, advance).heightfield


def random_loadings(pile_seed: int, *, rng_seed: int, n: int, jitter: bool = True):
    """Yield ``n`` chained random loadings ``(pile before, pose [3], a_load [4], result)``.

    One uniform action per pose, each loading from the pile the previous one left
    (the open-loop rollouts and benchmarks use it).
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


def samples_of(pile_seed: int, rows) -> dict:
    """Sample arrays [n, ...] per FIELDS from ``random_poses`` rows."""
    out = {k: [] for k in FIELDS}
    for step, hf, pose, acts, results in rows:
        h_phi, h_psi = cutout(hf, pose, PHI_WINDOW), cutout(hf, pose, PSI_WINDOW)
        for a, r in zip(acts, results, strict=True):
            for name, v in (("h_phi", h_phi), ("h_phi_after", cutout(r.heightfield, pose,
                                                                      PHI_WINDOW)),
                            ("h_psi", h_psi), ("a_load", a), ("mtw", (r.mass, r.time, r.work)),
                            ("pose", pose), ("pile", pile_seed), ("step", step)):
                out[name].append(v)
    return {k: np.asarray(v, dtype=FIELDS[k][1]).reshape(-1, *FIELDS[k][0])
            for k, v in out.items()}


def sample_episode(pile_seed: int, *, rng_seed: int, n: int, actions: int = ACTIONS_PER_POSE,
                   chain: int = CHAIN, jitter: bool = True) -> dict:
    """The first ``n`` samples of one pile's episode as sample arrays [n, ...] per FIELDS."""
    poses = -(-n // actions)
    rows = random_poses(pile_seed, rng_seed=rng_seed, chain=chain, poses=poses,
                        actions=actions, jitter=jitter)
    return {k: v[:n] for k, v in samples_of(pile_seed, rows).items()}


def _episode(spec: DatasetSpec, e: int) -> tuple[int, dict]:
    a, b = spec.rows(e)
    return e, sample_episode(spec.first_pile + e, rng_seed=spec.seed, n=b - a,
                             actions=spec.actions, chain=spec.chain)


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
    want = spec.attrs()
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
    if have.get("samples") is None or have.get("seed") is None:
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
    made = g.attrs.get("simulator")
    if made != SIM_VERSION:
        raise InputError(f"{path} was made with simulator {made or 'sim-1'}, this is "
                         f"{SIM_VERSION}: regenerate it with `wlplan dataset`")
    made = g.attrs.get("windows")
    if made != windows_record():
        raise InputError(f"{path} holds windows {made or 'of an earlier placement'}, this "
                         f"model's are {windows_record()}: regenerate it with `wlplan dataset`")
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
