"""The Ray edge: worker actors and the batched evaluation they run."""

from wlplan.workers.evaluation import candidate_poses, evaluate_states, expand_states

__all__ = ["WorkerPool", "candidate_poses", "evaluate_states", "expand_states"]


def __getattr__(name):
    if name == "WorkerPool":  # importing Ray is deferred until a pool is wanted
        from wlplan.workers.pool import WorkerPool

        return WorkerPool
    raise AttributeError(f"module 'workers' has no attribute {name!r}")
