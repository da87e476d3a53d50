from pathlib import Path

import pytest
from wlplan.engine.job import load_job, parse_job
from wlplan.models.errors import InputError

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_defaults_are_the_reference_scenario():
    job = parse_job({})
    (s,) = job.searches
    assert (s.strategy, s.depth, s.horizon, s.closed_loop) == ("greedy", 1, 15, False)
    assert s.weights == (2.0, 1.0, 1.0)
    assert s.label == "seed-0/N15/greedy-d1"


def test_sweeps_expand_and_deduplicate():
    job = parse_job({"horizon": 5, "sweep": [
        {"piles": [0, 1], "strategies": ["greedy", "tree"], "depths": [1, 3]},
        {"piles": [1], "strategies": ["greedy"]},  # already in the first sweep
        {"piles": [1], "strategies": ["tree"], "depths": [3], "weights": [2, 1, 4],
         "closed_loop": [False, True]},
    ]})
    labels = [s.label for s in job.searches]
    assert len(labels) == len(set(labels)) == 2 * 3 + 2
    assert "seed-1/N5/tree-d3-w2-1-4-closed" in labels


@pytest.mark.parametrize("name", ["reference.toml", "study.toml", "study-2core.toml"])
def test_shipped_job_files_are_valid(name):
    job = load_job(EXAMPLES / name)
    assert job.searches


@pytest.mark.parametrize(
    "data, message",
    [
        ({"sweep": [{"depth": [1]}]}, "unknown key(s) depth"),
        ({"sweep": [{"piles": [True]}]}, "seeds (int)"),
        ({"sweep": [{"piles": [{"path": 3}]}]}, "needs path"),
        ({"closed_loop": "yes"}, "true or false"),
        ({"region": [0, 0, 0, 1]}, "empty"),
        ({"sweep": [{"strategies": ["tree"], "depths": [2.5]}]}, "integers"),
        ({"model": "gpt"}, "model must be"),
        ({"sweep": "x"}, "list of tables"),
    ],
)
def test_bad_jobs(data, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_job(data)
