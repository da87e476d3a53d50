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

from models.errors import InputError
from models.listup import listup
from models.pile import reference_pile
from models.simulator import simulate
from models.window import PHI_WINDOW, PSI_WINDOW, cutout

LOADINGS_PER_PILE = 31  # samples per episode: piles changed by 0–30 earlier loadings
FIRST_TRAIN_PILE = 100  # training piles are seeds 100, 101, ...; 0–9 stay unseen
POSE_JITTER = (0.15, math.radians(5.0))  # m, rad: uniform ± around a listup pose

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


def _open_store(path: Path, spec: DatasetSpec):
    """The store at ``path``, created for ``spec`` or checked against it on resume."""
    import zarr

    want = {"samples": spec.samples, "seed": spec.seed, "first_pile": spec.first_pile,
            "per_pile": spec.per_pile}
    if path.exists():
        g = zarr.open_group(str(path), mode="a")
        have = {k: g.attrs.get(k) for k in want}
        if have != want:
            raise InputError(f"{path} holds a different dataset {have}; asked for {want}")
        return g
    g = zarr.open_group(str(path), mode="w")
    for name, (shape, dtype) in FIELDS.items():
        g.create_array(name, shape=(spec.samples, *shape), chunks=(spec.per_pile, *shape),
                       dtype=dtype, fill_value=0)
    g.create_array("done", shape=(spec.episodes,), chunks=(1,), dtype="bool", fill_value=False)
    g.attrs.update(want)
    return g


def generate(path, spec: DatasetSpec, *, workers: int | None = None,
             progress: bool = True) -> int:
    """Fill the Zarr store at ``path`` with ``spec``'s loadings; returns episodes computed now.

    Episodes already ticked off in ``done`` are skipped, so an interrupted run
    resumes where it stopped. An episode's rows are exactly one chunk per array,
    written before its tick, so a half-written episode is simply recomputed.
    """
    from tqdm import tqdm

    g = _open_store(Path(path), spec)
    todo = [e for e in range(spec.episodes) if not g["done"][e]]
    workers = workers or os.cpu_count() or 1
    left = sum(b - a for a, b in map(spec.rows, todo))
    bar = tqdm(total=spec.samples, initial=spec.samples - left, unit="loading",
               disable=not progress)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_episode, spec, e) for e in todo]
        for fut in as_completed(futures):
            e, data = fut.result()
            a, b = spec.rows(e)
            for name in FIELDS:
                g[name][a:b] = data[name]
            g["done"][e] = True
            bar.update(b - a)
    bar.close()
    return len(todo)


def load(path) -> dict:
    """Every field of a complete store as in-memory arrays [N, ...]."""
    import zarr

    path = Path(path)
    if not path.exists():
        raise InputError(f"dataset not found: {path}")
    try:
        g = zarr.open_group(str(path), mode="r")
        names = set(g.keys())
    except Exception as exc:  # not a Zarr group, or a damaged one
        raise InputError(f"{path} is not a readable Zarr store ({type(exc).__name__}: "
                         f"{exc})") from None
    missing = sorted({"done", *FIELDS} - names)
    if missing:
        raise InputError(f"{path} is not a wlplan dataset (no {', '.join(missing)}); make one "
                         "with `wlplan dataset`")
    done = np.asarray(g["done"][:])
    if not done.all():
        raise InputError(f"{path} is incomplete ({int(done.sum())}/{done.size} piles); "
                         "rerun `wlplan dataset` with the same arguments to finish it")
    return {name: np.asarray(g[name][:]) for name in FIELDS}
