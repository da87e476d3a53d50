"""Evaluators: answer the search's batched requests (``engine.search``).

* :class:`SerialEvaluator` — one prediction at a time, no batching, no cache:
  the paper's way and our baseline.
* :class:`BatchedEvaluator` — every (state, candidate) pair of a request in one
  world-model call and one V-turn look-up, with an in-memory memo of states it
  has already evaluated or expanded (content-hashed).

Both count *requested* predictions (what Algorithm 1 asks for) and *computed*
ones (after the memo), and Φ expansions likewise (SPEC §4).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine.search import Candidates, Evaluate, Expand, Settings
from models.heightfield import Heightfield
from models.listup import listup
from models.world_model import LoadPrediction, WorldModel


class VTurnCosts(Protocol):
    """Anything with the V-turn table's batched ``lookup`` (models.vturn_table.VTurnTable)."""

    def lookup(self, poses: np.ndarray, mass: np.ndarray): ...


@dataclass
class Counters:
    """Predictions (SPEC §4) and Φ expansions, requested and computed."""

    requested: int = 0
    computed: int = 0
    expansions_requested: int = 0
    expansions_computed: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def state_hash(hf: Heightfield) -> str:
    """Content hash of a pile state: its heights' bytes, shape, origin and cell size."""
    h = hashlib.sha256(hf.z.tobytes())
    h.update(repr((hf.z.shape, hf.origin, hf.cell)).encode())
    return h.hexdigest()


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
    keep = (th >= grid.theta[0]) & (th <= grid.theta[-1])
    return poses[keep]


class SerialEvaluator:
    """The paper's way: one (state, candidate) prediction at a time, nothing remembered."""

    def __init__(self, model: WorldModel, vturn: VTurnCosts, *, candidates=candidate_poses):
        self.model, self.vturn, self.candidates = model, vturn, candidates
        self.counters = Counters()

    def handle(self, request):
        if isinstance(request, Evaluate):
            return self.evaluate(request)
        if isinstance(request, Expand):
            return self.expand(request)
        raise TypeError(f"unknown request {type(request).__name__}")

    def evaluate(self, req: Evaluate) -> list[Candidates]:
        out = []
        for hf in req.states:
            poses = self.candidates(hf, req.settings.region, self.vturn)
            rows = [self._predict([hf], poses[i : i + 1], req.settings) for i in range(len(poses))]
            self.counters.requested += len(poses)
            self.counters.computed += len(poses)
            out.append(_stack(poses, rows))
        return out

    def expand(self, req: Expand) -> list[Heightfield]:
        self.counters.expansions_requested += len(req.states)
        self.counters.expansions_computed += len(req.states)
        return [self.model.expand([h], p[None], a[None])[0]
                for h, p, a in zip(req.states, req.poses, req.a_load, strict=True)]

    def _predict(self, piles, poses, settings: Settings) -> tuple[LoadPrediction, np.ndarray]:
        """World model (ψ + optimal action, or the fixed action) and V-turn costs."""
        if settings.fixed_action is None:
            pred = self.model.plan_loads(piles, poses, weights=settings.weights,
                                         norm=settings.norm)
        else:
            a = np.tile(np.asarray(settings.fixed_action, dtype=np.float64), (len(poses), 1))
            pred = self.model.predict_loads(piles, poses, a)
        return pred, self._vturn(poses, pred.mass)

    def _vturn(self, poses: np.ndarray, mass: np.ndarray) -> np.ndarray:
        if len(poses) == 0:
            return np.zeros((0, 4))
        top = getattr(getattr(self.vturn, "grid", None), "mass", (np.inf,))[-1]
        # Predicted masses are model outputs, not user input: keep them on the table.
        v = self.vturn.lookup(poses, np.clip(mass, 0.0, top))
        return np.column_stack([v[0], v[1], v[2], v[3]])


class BatchedEvaluator(SerialEvaluator):
    """All pairs of a request in one model call; states and expansions memoised by content."""

    def __init__(self, model: WorldModel, vturn: VTurnCosts, *, candidates=candidate_poses,
                 memo: bool = True):
        super().__init__(model, vturn, candidates=candidates)
        self.memo = memo
        self._evals: dict[tuple, Candidates] = {}
        self._children: dict[tuple, Heightfield] = {}

    def evaluate(self, req: Evaluate) -> list[Candidates]:
        keys = [(state_hash(h), req.settings) for h in req.states]
        todo: dict[tuple, Heightfield] = {}
        for k, h in zip(keys, req.states, strict=True):
            if k not in self._evals and k not in todo:
                todo[k] = h
        poses = {k: self.candidates(h, req.settings.region, self.vturn) for k, h in todo.items()}
        if todo:
            piles = [h for k, h in todo.items() for _ in range(len(poses[k]))]
            allp = np.concatenate([poses[k] for k in todo] + [np.zeros((0, 3))])
            pred, vt = self._predict(piles, allp, req.settings)
            at = 0
            for k in todo:
                n = len(poses[k])
                self._evals[k] = _slice(poses[k], pred, vt, at, at + n)
                self.counters.computed += n
                at += n
        out = [self._evals[k] for k in keys]
        self.counters.requested += sum(len(c) for c in out)
        if not self.memo:
            self._evals.clear()
        return out

    def expand(self, req: Expand) -> list[Heightfield]:
        keys = [(state_hash(h), p.tobytes(), a.tobytes())
                for h, p, a in zip(req.states, req.poses, req.a_load, strict=True)]
        todo = [i for i, k in enumerate(keys) if k not in self._children]
        todo = list({keys[i]: i for i in reversed(todo)}.values())[::-1]  # first of duplicates
        if todo:
            new = self.model.expand([req.states[i] for i in todo], req.poses[todo],
                                    req.a_load[todo])
            for i, h in zip(todo, new, strict=True):
                self._children[keys[i]] = h
        self.counters.expansions_requested += len(keys)
        self.counters.expansions_computed += len(todo)
        out = [self._children[k] for k in keys]
        if not self.memo:
            self._children.clear()
        return out


def _stack(poses: np.ndarray, rows) -> Candidates:
    if not rows:
        return Candidates(poses.reshape(0, 3), np.zeros((0, 4)), np.zeros((0, 3)),
                          np.zeros((0, 4)))
    a = np.concatenate([p.a_load for p, _ in rows])
    load = np.concatenate([np.column_stack([p.mass, p.time, p.work]) for p, _ in rows])
    vt = np.concatenate([v for _, v in rows])
    return Candidates(poses, a, load, vt)


def _slice(poses, pred: LoadPrediction, vt: np.ndarray, lo: int, hi: int) -> Candidates:
    load = np.column_stack([pred.mass[lo:hi], pred.time[lo:hi], pred.work[lo:hi]])
    return Candidates(poses, pred.a_load[lo:hi].reshape(-1, 4), load.reshape(-1, 3),
                      vt[lo:hi].reshape(-1, 4))


def run(search, evaluator):
    """Drive a search generator with an evaluator until it returns its result."""
    try:
        request = next(search)
        while True:
            request = search.send(evaluator.handle(request))
    except StopIteration as stop:
        return stop.value
