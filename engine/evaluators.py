"""Evaluators: answer the search's batched requests (``engine.search``).

* :class:`SerialEvaluator` — one prediction at a time, no batching, no cache:
  the paper's way and our baseline.
* :class:`BatchedEvaluator` — every (state, candidate) pair of a request in one
  world-model call and one V-turn look-up, with an in-memory memo of states it
  has already evaluated or expanded (content-hashed).

Both count *requested* predictions (what Algorithm 1 asks for) and *computed*
ones (after the memo), and Φ expansions likewise (SPEC §4). The evaluation
itself is ``workers.evaluation``, the same code the Ray workers run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from wlplan.engine.cache import state_hash
from wlplan.engine.search import Evaluate, Expand
from wlplan.models.candidates import ROW, Candidates
from wlplan.models.heightfield import Heightfield
from wlplan.models.world_model import WorldModel
from wlplan.workers.evaluation import candidate_poses, evaluate_states, expand_states, predict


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
        s, out = req.settings, []
        for hf in req.states:
            poses = self.candidates(hf, s.region, self.vturn)
            rows = [predict(self.model, self.vturn, [hf], poses[i : i + 1], s)
                    for i in range(len(poses))]
            self.counters.requested += len(poses)
            self.counters.computed += len(poses)
            out.append(Candidates.from_rows(np.concatenate(rows + [np.zeros((0, ROW))])))
        return out

    def expand(self, req: Expand) -> list[Heightfield]:
        self.counters.expansions_requested += len(req.states)
        self.counters.expansions_computed += len(req.states)
        return [expand_states(self.model, [h], p[None], a[None])[0]
                for h, p, a in zip(req.states, req.poses, req.a_load, strict=True)]


class BatchedEvaluator(SerialEvaluator):
    """All pairs of a request in one model call; states and expansions memoised by content."""

    def __init__(self, model: WorldModel, vturn: VTurnCosts, *, candidates=candidate_poses):
        super().__init__(model, vturn, candidates=candidates)
        self._evals: dict[tuple, Candidates] = {}
        self._children: dict[tuple, Heightfield] = {}

    def evaluate(self, req: Evaluate) -> list[Candidates]:
        keys = [(state_hash(h), req.settings) for h in req.states]
        todo: dict[tuple, Heightfield] = {}
        for k, h in zip(keys, req.states, strict=True):
            if k not in self._evals and k not in todo:
                todo[k] = h
        rows = evaluate_states(self.model, self.vturn, list(todo.values()), req.settings,
                               candidates=self.candidates)
        for k, r in zip(todo, rows, strict=True):
            self._evals[k] = Candidates.from_rows(r)
            self.counters.computed += len(r)
        out = [self._evals[k] for k in keys]
        self.counters.requested += sum(len(c) for c in out)
        return out

    def expand(self, req: Expand) -> list[Heightfield]:
        keys = [(state_hash(h), p.tobytes(), a.tobytes())
                for h, p, a in zip(req.states, req.poses, req.a_load, strict=True)]
        first: dict[tuple, int] = {}
        for i, k in enumerate(keys):
            if k not in self._children and k not in first:
                first[k] = i
        todo = list(first.values())
        new = expand_states(self.model, [req.states[i] for i in todo], req.poses[todo],
                            req.a_load[todo])
        for i, h in zip(todo, new, strict=True):
            self._children[keys[i]] = h
        self.counters.expansions_requested += len(keys)
        self.counters.expansions_computed += len(todo)
        out = [self._children[k] for k in keys]
        return out


def run(search, evaluator):
    """Drive a search generator with an evaluator until it returns its result."""
    try:
        request = next(search)
        while True:
            request = search.send(evaluator.handle(request))
    except StopIteration as stop:
        return stop.value
