"""The planning engine: look-ahead search, evaluators, job graph, cache and CLI."""

from wlplan.engine.evaluators import BatchedEvaluator, SerialEvaluator, run
from wlplan.engine.job import Job, load_job, parse_job
from wlplan.engine.piles import PileSource
from wlplan.engine.search import STRATEGIES, Settings, decide, plan
from wlplan.engine.settings import SearchSettings

__all__ = [
    "STRATEGIES", "BatchedEvaluator", "Job", "PileSource", "SearchSettings", "SerialEvaluator",
    "Settings", "decide", "load_job", "parse_job", "plan", "run", "run_job",
]


def __getattr__(name):
    if name == "run_job":  # imports the coordinator and, through it, Ray on use
        from wlplan.engine.runner import run_job

        return run_job
    raise AttributeError(f"module 'engine' has no attribute {name!r}")
