"""The evaluation a worker runs: candidates, loading predictions and V-turn costs.

Plain functions of (world model, V-turn table, piles); the Ray actors in
``workers.actor`` and the in-process evaluators of ``engine.evaluators`` both
call them, so a distributed answer is computed by the same code as a local one.
Answers are candidate rows (:meth:`models.candidates.Candidates.to_rows`): one array
per state travels back from a worker and is stored as it is.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from wlplan.models.candidates import ROW, Candidates, Settings
from wlplan.models.digest import remember_digests
from wlplan.models.heightfield import Heightfield
from wlplan.models.listup import listup


def candidate_poses(hf: Heightfield, region, vturn) -> np.ndarray:
    """listup candidates [I, 3] that the V-turn table covers (it never extrapolates).

    Headings outside the table's heading axis face away from the truck's side of
    the pile (pocket side walls); they are dropped rather than guessed.
    """
    poses = listup(hf, region=region)
    grid = getattr(vturn, "grid", None)
    if grid is None or len(poses) == 0:
        return poses
    th = poses[:, 2]
    return poses[(th >= grid.theta[0]) & (th <= grid.theta[-1])]


def predict(model, vturn, piles: list, poses: np.ndarray, settings: Settings) -> np.ndarray:
    """Candidate rows [B, ROW] for (pile, pose) pairs: optimal (or the settings' fixed)
    action, predicted M/T/W, V-turn costs."""
    if len(poses) == 0:
        return np.zeros((0, ROW))
    if settings.fixed_action is None:
        pred = model.plan_loads(piles, poses, weights=settings.weights, norm=settings.norm)
    else:
        a = np.tile(np.asarray(settings.fixed_action, dtype=np.float64), (len(poses), 1))
        pred = model.predict_loads(piles, poses, a)
    top = getattr(getattr(vturn, "grid", None), "mass", (np.inf,))[-1]
    # Predicted masses are model outputs, not user input: keep them on the table.
    v = vturn.lookup(poses, np.clip(pred.mass, 0.0, top))
    return Candidates(poses, pred.a_load, np.column_stack([pred.mass, pred.time, pred.work]),
                      np.column_stack([v[0], v[1], v[2], v[3]])).to_rows()


def evaluate_states(model, vturn, states: list, settings: Settings, *,
                    candidates=candidate_poses) -> list[np.ndarray]:
    """Candidate rows of every candidate at each state, in one batched model call."""
    poses = [candidates(h, settings.region, vturn) for h in states]
    piles = [h for h, p in zip(states, poses, strict=True) for _ in range(len(p))]
    rows = predict(model, vturn, piles, np.concatenate(poses + [np.zeros((0, 3))]), settings)
    out, at = [], 0
    for p in poses:
        out.append(rows[at : at + len(p)])
        at += len(p)
    return out


def expand_states(model, states: list, poses: np.ndarray, a_load: np.ndarray) -> list:
    """Φ for a batch of (state, pose, action) triples."""
    if len(states) == 0:
        return []
    return model.expand(list(states), np.asarray(poses, np.float64),
                        np.asarray(a_load, np.float64))


def diff_patch(parent: np.ndarray, child: np.ndarray) -> tuple[int, int, int, int, np.ndarray]:
    """The smallest box (rows r0:r1, cols c0:c1) outside which ``child`` equals ``parent``,
    and the child's heights inside it: a loading changes a few m² of a map of ~600 m²,
    so a worker sends this instead of the whole [ny, nx] child."""
    rows = np.flatnonzero((parent != child).any(axis=1))
    if len(rows) == 0:
        return 0, 0, 0, 0, np.zeros((0, 0), child.dtype)
    cols = np.flatnonzero((parent[rows[0] : rows[-1] + 1] != child[rows[0] : rows[-1] + 1])
                          .any(axis=0))
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    return r0, r1, c0, c1, np.ascontiguousarray(child[r0:r1, c0:c1])


class Child(NamedTuple):
    """A Φ expansion's answer: the child ``state`` and the box its loading changed, the
    parent's cells [r0 : r0 + h, c0 : c0 + w] set to ``box`` [h, w] m (the cache keeps
    the box, not the map)."""

    state: Heightfield
    r0: int
    c0: int
    box: np.ndarray


def child_of(parent: Heightfield, state: Heightfield) -> Child:
    """``state`` with the box in which it differs from ``parent`` (:func:`diff_patch`)."""
    r0, _, c0, _, box = diff_patch(parent.z, state.z)
    return Child(state, r0, c0, box)


def rebuild_child(parent: Heightfield, patch: tuple) -> Child:
    """The child a worker sent as ``(r0, r1, c0, c1, box, digests)`` (``diff_patch`` plus
    ``models.digest.state_digests``): the parent with the box set, its digests attached
    as sent (they are of the same bytes). Its heights are made where they are read
    (``Heightfield.patched``): the coordinator reads none."""
    r0, _, c0, _, box, sent = patch
    state = parent.patched(r0, c0, box)
    remember_digests(state, sent)
    return Child(state, r0, c0, box)


def apply_patch(parent: np.ndarray, patch: tuple) -> np.ndarray:
    """Inverse of :func:`diff_patch`: the child's heights, bit for bit."""
    r0, r1, c0, c1, box = patch
    z = np.array(parent, copy=True)
    z[r0:r1, c0:c1] = box
    return z


# --- how a batch's answer travels back from a worker ----------------------------------
# Ray sends each array of a return value as a buffer of its own, at a cost per buffer many
# times a small array's copy; a batch's answer goes as one array and a few numbers.


def pack_rows(rows: list[np.ndarray]) -> tuple[np.ndarray, list[int]]:
    """A batch's candidate rows, one [I_k, ROW] array per state, as one [ΣI, ROW] array and
    the I_k."""
    counts = [len(r) for r in rows]
    flat = np.concatenate(rows + [np.zeros((0, ROW))]).astype(np.float64, copy=False)
    return flat, counts


def unpack_rows(packed: tuple[np.ndarray, list[int]]) -> list[np.ndarray]:
    """Inverse of :func:`pack_rows`: one [I_k, ROW] array per state, each its own copy.

    Copies, not views: the one array may live in Ray's object store, and a view kept
    in the state cache would pin the whole answer there (the store spills to disk
    once the cache's views fill it, and every fetch after that waits for the disk)."""
    flat, counts = packed
    ends = np.cumsum(counts)
    return [flat[e - n : e].copy() for n, e in zip(counts, ends, strict=True)]


def pack_patches(patches: list[tuple]) -> tuple[list[tuple], np.ndarray]:
    """Patches ``(r0, r1, c0, c1, box, digests)`` as their numbers and digests, and every
    box's heights end to end in one float32 array."""
    meta = [(r0, r1, c0, c1, digests) for r0, r1, c0, c1, _, digests in patches]
    flat = np.concatenate([np.ravel(p[4]) for p in patches] + [np.zeros(0, np.float32)])
    return meta, flat.astype(np.float32, copy=False)


def unpack_patches(packed: tuple[list[tuple], np.ndarray]) -> list[tuple]:
    """Inverse of :func:`pack_patches`: each box [r1 − r0, c1 − c0] float32 m its own
    copy, for the reason :func:`unpack_rows` gives (a cached child keeps its box)."""
    meta, flat = packed
    out, at = [], 0
    for r0, r1, c0, c1, digests in meta:
        n = (r1 - r0) * (c1 - c0)
        out.append((r0, r1, c0, c1, flat[at : at + n].reshape(r1 - r0, c1 - c0).copy(),
                    digests))
        at += n
    return out
