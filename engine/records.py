"""The records a run writes, as types: a search's ``results.json`` and a job's ``job.json``.

:class:`SearchRecord` is the machine-readable result of one search (SPEC §5): its
settings, every cycle as planned (predicted by the world model) and as executed in
the reference simulator, the totals, the objective and the prediction counts.
:class:`JobSummary` is what one ``wlplan run`` did: its wall-clock, rounds, cache
counts, machine and workers, with the earlier runs whose results the folder still
holds. Both are written with ``to_json`` and read back with ``from_json`` (checked:
``engine/schema.py``) by the run that writes them, the reuse check and ``wlplan
report``. Units are SI throughout, angles in the JSON in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from wlplan.engine import schema
from wlplan.engine.cache import CacheStats
from wlplan.engine.piles import PileSource
from wlplan.engine.schema import option
from wlplan.engine.search import STRATEGIES
from wlplan.models.scenario import (
    DIG_REGION,
    DUMP_TIME,
    RECEIVER_POSE,
    Normalisation,
    Region,
    load_cost,
)
from wlplan.models.simulator import SIM_VERSION

SUBTASKS = ("load", "vturn1", "vturn2", "dump")


class _Record:
    """``to_json`` and ``from_json`` for the record types below."""

    def to_json(self) -> dict:
        return schema.to_json(self)

    @classmethod
    def from_json(cls, data, source="record"):
        return schema.from_json(cls, data, source)


@dataclass(frozen=True)
class Pose(_Record):
    """A pose on the map as the records write it."""

    x_m: float
    y_m: float
    theta_deg: float  # CCW from +x

    @classmethod
    def of(cls, pose) -> Pose:
        """From (x m, y m, θ rad)."""
        return cls(float(pose[0]), float(pose[1]), math.degrees(float(pose[2])))

    def rad(self) -> tuple[float, float, float]:
        """(x m, y m, θ rad)."""
        return self.x_m, self.y_m, math.radians(self.theta_deg)


@dataclass(frozen=True)
class MTW(_Record):
    """Mass, time and work of one subtask (or a sum of them)."""

    M_kg: float
    T_s: float
    W_J: float


@dataclass(frozen=True)
class Subtasks(_Record):
    """One cycle's M, T, W by subtask: the loading, V-turn-1 and -2, the dump."""

    load: MTW
    vturn1: MTW
    vturn2: MTW
    dump: MTW

    @classmethod
    def of(cls, load, vturn) -> Subtasks:
        """From a loading's [M kg, T s, W J] and the V-turns' [t1 s, w1 J, t2 s, w2 J]."""
        return cls(MTW(float(load[0]), float(load[1]), float(load[2])),
                   MTW(0.0, float(vturn[0]), float(vturn[1])),
                   MTW(0.0, float(vturn[2]), float(vturn[3])), MTW(0.0, DUMP_TIME, 0.0))

    def parts(self) -> tuple[MTW, ...]:
        return tuple(getattr(self, s) for s in SUBTASKS)


@dataclass(frozen=True)
class Sums(Subtasks):
    """Subtasks summed over the cycles of a search, and their total."""

    total: MTW

    @classmethod
    def over(cls, cycles: list[Subtasks]) -> Sums:
        sums = [MTW(*(sum(getattr(getattr(c, s), q) for c in cycles)
                      for q in ("M_kg", "T_s", "W_J"))) for s in SUBTASKS]
        total = MTW(*(sum(getattr(m, q) for m in sums) for q in ("M_kg", "T_s", "W_J")))
        return cls(*sums, total)


@dataclass(frozen=True)
class CycleRecord(_Record):
    """One loading cycle: the decision, what the world model predicted, what happened."""

    cycle: int = option(min=1)  # 1 … N
    dig_pose: Pose
    a_load: tuple[float, ...]  # the bucket-filling controller's 4 parameters
    candidates: int  # dig candidates the decision chose among
    predictions_requested: int
    q: float  # Eq. (Q) value of the chosen candidate
    predicted: Subtasks
    executed: Subtasks


@dataclass(frozen=True)
class Totals(_Record):
    """The search's sums, as the world model predicted them and as the simulator ran them."""

    predicted: Sums
    executed: Sums


@dataclass(frozen=True)
class Objective(_Record):
    """Σ wᵀP over the cycles (paper Eq. 1), as predicted and as executed."""

    predicted: float
    executed: float


@dataclass(frozen=True)
class Counts(_Record):
    """What a search asked for, and what it caused to be computed (the rest was cached)."""

    requested: int
    computed: int


@dataclass(frozen=True, kw_only=True)
class ScenarioRecord(_Record):
    """The pile, site and objective a search ran with (its SearchSettings, as written)."""

    pile: PileSource
    # a record that leaves the site out ran at the reference one
    receiver: Pose = Pose.of(RECEIVER_POSE)
    region: Region = DIG_REGION
    horizon: int = option(min=1)
    weights: tuple[float, float, float]
    norm: Normalisation

    @classmethod
    def of(cls, s) -> ScenarioRecord:
        """From a :class:`engine.settings.SearchSettings`."""
        return cls(pile=s.pile, receiver=Pose.of(s.receiver), region=s.region,
                   horizon=s.horizon, weights=s.weights, norm=s.norm)


@dataclass(frozen=True, kw_only=True)
class SearchRecord(_Record):
    """``results.json``: the result of one search (SPEC §5)."""

    KIND = "a wlplan result"

    scenario: ScenarioRecord
    simulator: str  # the simulator version the executed M, T, W come from
    pile: str | int = option(what="a string or integer")  # the pile's label
    seed: int | None  # the reference pile seed, None for a pile from a file
    strategy: str = option(choices=STRATEGIES)
    depth: int = option(min=1)
    closed_loop: bool
    cycles: tuple[CycleRecord, ...] = option(nonempty=True)
    totals: Totals
    objective: Objective
    predictions: Counts  # (state, candidate) predictions, SPEC §4
    expansions: Counts  # Φ expansions
    wall_clock_s: float  # the search's; a job's searches share one job graph
    world_model: str  # the world model's identity
    evaluator: str | None = option(default=None, omit=True)  # wlplan plan's serial/batched
    label: str | None = option(default=None, omit=True)  # the folder under a job's OUT
    search_key: str | None = option(default=None, omit=True)  # engine.reuse.search_key
    wall_clock_s_job: float | None = option(default=None, omit=True)  # the job graph's
    # the file it was read from: not part of the record
    source: Path | None = field(default=None, compare=False, repr=False,
                                metadata={"json": False})

    @classmethod
    def read(cls, path: Path) -> SearchRecord:
        """The record in ``path``; InputError naming the file if it is not one."""
        import json

        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            from wlplan.models.errors import InputError

            raise InputError(f"{path} is not readable JSON ({exc}); rerun its search or move "
                             "it aside") from None
        return replace(cls.from_json(data, path), source=Path(path))


def search_record(*, settings, plan, executed, counters: dict, wall_s: float,
                  world_model: str, **extra) -> SearchRecord:
    """The record of one finished search: its plan (``engine.search.Plan``) and the
    cycles as executed (``engine.execute.Executed``). ``extra``: the optional fields."""
    cycles = tuple(
        CycleRecord(cycle=n + 1, dig_pose=Pose.of(c.pose), a_load=tuple(float(v) for v in c.a_load),
              candidates=c.n_candidates, predictions_requested=c.predictions, q=c.q,
              predicted=Subtasks.of(c.load, c.vturn), executed=Subtasks.of(e.load, e.vturn))
        for n, (c, e) in enumerate(zip(plan.cycles, executed, strict=True)))

    def objective(kind: str) -> float:
        return sum(float(load_cost(k.load.M_kg, sum(p.T_s for p in k.parts()),
                                   sum(p.W_J for p in k.parts()), weights=settings.weights,
                                   norm=settings.norm))
                   for k in (getattr(c, kind) for c in cycles))

    return SearchRecord(
        scenario=ScenarioRecord.of(settings), simulator=SIM_VERSION, pile=settings.pile.label(),
        seed=settings.pile.seed if settings.pile.path is None else None,
        strategy=settings.strategy, depth=settings.depth, closed_loop=settings.closed_loop,
        cycles=cycles,
        totals=Totals(*(Sums.over([getattr(c, k) for c in cycles])
                        for k in ("predicted", "executed"))),
        objective=Objective(objective("predicted"), objective("executed")),
        predictions=Counts(counters["requested"], counters["computed"]),
        expansions=Counts(counters["expansions_requested"], counters["expansions_computed"]),
        wall_clock_s=wall_s, world_model=world_model, **extra)


@dataclass(frozen=True)
class Machine(_Record):
    """Where a run's driver ran: what a reader needs to compare wall-clocks."""

    cpu: str
    cores: int | None = option(min=1)
    memory_gib: float | None
    python: str
    system: str

    @classmethod
    def here(cls) -> Machine:
        import os
        import platform

        cpu = ""
        try:
            for line in Path("/proc/cpuinfo").read_text().splitlines():
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
        except OSError:
            pass
        try:
            mem = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
        except (ValueError, OSError, AttributeError):
            mem = None
        return cls(cpu or platform.processor() or platform.machine(), os.cpu_count(), mem,
                   platform.python_version(), platform.system())


@dataclass(frozen=True)
class Worker(_Record):
    """One worker actor's counters (``workers.actor.EvaluationWorker.info``)."""

    node_id: str
    pid: int
    core: int | None  # the core it is pinned to, where the OS allows
    calls: int
    rows: int
    busy_s: float  # evaluating (wall-clock)
    fetch_s: float  # unpacking the pile states its calls were sent (workers.states)
    model: str
    # its CPU time while evaluating: busy_s less the time the OS gave its core to others
    cpu_s: float = option(default=0.0, omit=True)
    # pile states it holds at the end, sent lately (workers.states)
    held: int = option(default=0, omit=True)
    # times it handed freed heap back to the OS (workers.actor._release_memory)
    trims: int = option(default=0, omit=True)
    # of its calls, those from a peer planning whole piles (workers.backends.AssistedBackend)
    assists: int = option(default=0, omit=True)


@dataclass(frozen=True)
class Computed(_Record):
    """What a run computed itself (the rest came from the cache or reused results)."""

    predictions: int
    expansions: int


@dataclass(frozen=True, kw_only=True)
class JobSummary(_Record):
    """``job.json``: what one run of a job did, and the earlier runs it builds on."""

    KIND = "a wlplan job summary"

    job: str  # the job's name
    searches: tuple[str, ...]  # labels of the searches it finished (all, if interrupted)
    interrupted: bool = option(default=False, omit=True)  # stopped by Ctrl-C or SIGTERM
    wall_clock_s: float  # the job graph
    # this process's CPU seconds (all its threads) over the job graph: the coordinator's
    # own cost, which on a machine it shares with its workers is taken from theirs
    driver_cpu_s: float | None = option(default=None, omit=True)
    reused_searches: int  # finished searches read back instead of run
    computed_this_run: Computed | None = option(default=None, omit=True)
    rounds: int
    shared_in_flight: int | None = option(default=None, omit=True)  # engine.coordinator
    cache: CacheStats
    workers: tuple[Worker, ...]
    machine: Machine
    total_wall_clock_s: float  # start to results written
    # The runs whose results OUT still holds, oldest first (engine.summary)
    previous_runs: tuple[JobSummary, ...] = option(default=(), omit=True)
    failed: dict[str, str] = option(default_factory=dict, omit=True)  # label -> why
    # Where the end to end went, seconds (engine.runner.PHASES): start-up, Ray, workers,
    # job graph, execution, plots, writes
    phases: dict[str, float] = option(default_factory=dict, omit=True)
    # searches executed and drawn by the aside process beside an in-process job graph
    # (engine.finish.Aside); the rest of a run without Ray workers, in this process
    finished_aside: int = option(default=0, omit=True)
