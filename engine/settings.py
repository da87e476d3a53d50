"""The settings of one search: what ``wlplan plan`` runs, and each search of a job.

Parsed once (from the command line or a job file entry) and validated when built, so
a :class:`SearchSettings` that exists is one that can run (up to what only the pile
can tell: :meth:`SearchSettings.check_site`). Everything in it goes into the search's
result record. The defaults are the reference scenario of SPEC §2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from wlplan.engine.piles import PileSource
from wlplan.engine.search import check_search
from wlplan.models.candidates import Settings
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield, check_pose
from wlplan.models.listup import EDGE_HEIGHT
from wlplan.models.scenario import (
    DIG_REGION,
    HORIZON,
    NORMALISATION,
    RECEIVER_POSE,
    WEIGHTS,
    Normalisation,
    Region,
)

DEFAULT_STRATEGY = "greedy"
TREE_DEPTH = 4  # the tree strategy's depth d where none is given (paper Table 2)
# Only the ratios of the weights matter (scaling all three scales every cost alike), so
# a bound loses nothing; it keeps the costs (a few units per cycle per unit weight, 86
# at most for an empty bucket) far from float overflow: at 1e308 every cost is inf and
# the chosen candidate arbitrary.
MAX_WEIGHT = 1e6


@dataclass(frozen=True, kw_only=True)
class SearchSettings:
    """One search: its pile and site, its objective, and the strategy that plans it."""

    pile: PileSource = field(default_factory=PileSource)
    """The initial pile: a reference seed (default pile 0) or a heightfield file."""
    strategy: str = DEFAULT_STRATEGY
    """nominal, max-loading, greedy or tree (paper §4.4)."""
    depth: int = 1
    """Look-ahead depth d of the tree strategy; the others look one loading ahead (1)."""
    horizon: int = HORIZON
    """N, the loading cycles planned."""
    closed_loop: bool = False
    """Replan every cycle from the pile the simulator left, instead of replaying the plan."""
    receiver: tuple[float, float, float] = RECEIVER_POSE
    """Dump pose: x m, y m, θ rad."""
    region: Region = DIG_REGION
    """Where digging is allowed, m."""
    weights: tuple[float, float, float] = WEIGHTS
    """w on P = [M0/M, T/T0, W/W0] (paper Eq. 1), each in [0, MAX_WEIGHT], not all 0."""
    norm: Normalisation = NORMALISATION
    """The characteristic M0, T0, W0 of P."""
    save_piles: bool = True
    """Write the per-cycle heightfields (Zarr) beside the result."""

    def __post_init__(self) -> None:
        check_search(self.strategy, self.depth, self.horizon)
        w = tuple(float(v) for v in self.weights)
        if (len(w) != 3 or not all(math.isfinite(v) and 0 <= v <= MAX_WEIGHT for v in w)
                or not any(w)):
            raise InputError(f"weights must be 3 numbers in [0, {MAX_WEIGHT:g}], not all 0, "
                             f"got {_compact(self.weights)}")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "receiver", tuple(float(v) for v in self.receiver))

    @property
    def label(self) -> str:
        """The search's results folder under a job's OUT, e.g. ``seed-0/N15/tree-d4``.

        Whatever differs from the reference scenario is part of the name (weights,
        receiver, region, closed loop), so two different searches never share a folder.
        """
        w = "" if self.weights == WEIGHTS else "-w" + "-".join(f"{v:g}" for v in self.weights)
        site = "" if self.receiver == tuple(RECEIVER_POSE) else "-recv" + "_".join(
            f"{v:g}" for v in (self.receiver[0], self.receiver[1], math.degrees(self.receiver[2])))
        if self.region != DIG_REGION:
            r = self.region
            site += "-region" + "_".join(f"{v:g}" for v in (r.x_min, r.x_max, r.y_min, r.y_max))
        loop = "-closed" if self.closed_loop else ""
        return (f"{self.pile.label()}/N{self.horizon}/{self.strategy}-d{self.depth}{w}{site}"
                f"{loop}")

    def evaluation(self) -> Settings:
        """What this search's evaluations depend on besides the pile (their cache key)."""
        return Settings(self.weights, self.norm, self.region)

    def check_site(self, hf: Heightfield) -> None:
        """Validate against the loaded pile: receiver on the map and clear of soil, and a
        dig region that overlaps the map."""
        check_pose(hf, self.receiver, what="receiver pose")
        ix = int(round((self.receiver[0] - hf.origin[0]) / hf.cell))
        iy = int(round((self.receiver[1] - hf.origin[1]) / hf.cell))
        if hf.z[max(iy - 10, 0) : iy + 11, max(ix - 10, 0) : ix + 11].max() > EDGE_HEIGHT:
            raise InputError(
                f"receiver pose ({self.receiver[0]:.1f}, {self.receiver[1]:.1f}) is inside the "
                "pile: a truck needs flat ground within 1 m"
            )
        x0, x1, y0, y1 = hf.extent
        r = self.region
        if r.x_max < x0 or r.x_min > x1 or r.y_max < y0 or r.y_min > y1:
            raise InputError("the dig region does not overlap the map")

    def is_reference_site(self) -> bool:
        """Whether receiver and dig region are the reference scenario's (the shipped
        V-turn table is built for those)."""
        return self.receiver == tuple(RECEIVER_POSE) and self.region == DIG_REGION


def _compact(values) -> str:
    """A tuple of numbers printed short (1e308 as 1e+308, not 309 digits)."""
    try:
        return "(" + ", ".join(f"{float(v):.4g}" for v in values) + ")"
    except (TypeError, ValueError):
        return repr(values)
