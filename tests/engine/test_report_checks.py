"""`wlplan report`: record and job.json checks, missing inputs, duplicates, figures."""

import json
import math
import re
import shutil
from dataclasses import replace

import matplotlib.figure
import numpy as np
import pytest
from wlplan.engine import report as report_mod
from wlplan.engine.cli import main
from wlplan.engine.job import parse_job
from wlplan.engine.records import Pose, SearchRecord
from wlplan.engine.report import write_report
from wlplan.engine.runner import run_job
from wlplan.engine.tables import table2_rows
from wlplan.models.errors import InputError
from wlplan.models.scenario import DIG_REGION, RECEIVER_POSE, Region
from wlplan.models.world_model import OracleWorldModel

MODEL = OracleWorldModel(actions=np.array([[1.0, 0.0, 0.5, 0.5]]))
GREEDY = "seed-0/N2/greedy-d1/results.json"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    job = {"model": "oracle", "horizon": 2, "sweep": [
        {"piles": [0, 1], "strategies": ["nominal", "greedy", "tree"], "depths": [1]}]}
    run_job(parse_job(job), out, workers=0, model=MODEL, progress=False)
    for pile in ("seed-0", "seed-1"):  # d = 4 needs N ≥ 4, too slow here: a hand-made one
        d4 = out / pile / "N2/tree-d4"
        shutil.copytree(out / pile / "N2/tree-d1", d4)
        _edit(d4 / "results.json", lambda r: r.update(depth=4, search_key=r["search_key"] + "4"))
    return out


@pytest.fixture
def copy(study, tmp_path):
    dst = tmp_path / "results"
    shutil.copytree(study, dst)
    return dst


def _edit(path, fn):
    rec = json.loads(path.read_text())
    fn(rec)
    path.write_text(json.dumps(rec))  # allow_nan: a NaN must reach the check as NaN


def _set(rec, keys, value):
    *head, last = keys
    for k in head:
        rec = rec[k]
    if value is KeyError:
        del rec[last]
    else:
        rec[last] = value


@pytest.mark.usefixtures("unrendered_figures")
def test_per_pile_table2_has_predicted_and_executed_rows(study, tmp_path):
    text = write_report(study, tmp_path / "r").read_text()
    rec = SearchRecord.read(study / GREEDY)
    for row in table2_rows(rec):
        want = report_mod._row(f"{rec.pile} | {row[0]} | {row[1]}", row[2:]) + " |"
        assert want in text
    assert "Mean over 2 piles, N = 2" in text
    assert re.search(r"\| greedy d=1 \| executed \|( [0-9.]+ \|){8} 2 \|", text)


@pytest.mark.usefixtures("unrendered_figures")
def test_mean_table2_says_when_rows_cover_different_piles(copy, tmp_path):
    shutil.rmtree(copy / "seed-1/N2/greedy-d1")
    text = write_report(copy, tmp_path / "r").read_text()
    assert "Rows are means over different piles" in text and "Mean over" not in text
    assert re.search(r"\| greedy d=1 \| executed \|( [0-9.]+ \|){8} 1 \|", text)
    assert re.search(r"\| nominal d=1 \| executed \|( [0-9.]+ \|){8} 2 \|", text)


@pytest.mark.usefixtures("unrendered_figures")
def test_a_search_found_twice_counts_once(study, copy, tmp_path, caplog):
    shutil.copytree(copy / "seed-0", copy / "backup" / "seed-0")
    for p in (copy / GREEDY, copy / "backup" / GREEDY):  # older records: the fallback key
        _edit(p, lambda r: r.pop("search_key"))
    n = len(list((copy / "seed-0").rglob("results.json")))
    text = write_report(copy, tmp_path / "r").read_text()
    assert f"{n} duplicate record(s) of the same search" in text
    assert f"{n} duplicate result record(s) dropped" in caplog.text
    table = text[text.index("## Table 2"):text.index("## Pile")]
    want = write_report(study, tmp_path / "want").read_text()
    assert table == want[want.index("## Table 2"):want.index("## Pile")]


@pytest.mark.parametrize(("keys", "value", "message"), [
    (("pile",), KeyError, "pile must be a string or integer, got nothing"),
    (("objective",), KeyError, "objective must be an object, got nothing"),
    (("scenario",), None, "scenario must be an object, got None"),
    (("cycles",), None, "cycles must be a non-empty list of objects, got None"),
    (("cycles",), "abc", "cycles must be a non-empty list of objects, got 'abc'"),
    (("cycles",), [], "cycles must be a non-empty list"),
    (("cycles", 0, "executed"), KeyError, "cycles[0].executed must be an object"),
    (("cycles", 1, "dig_pose"), KeyError, "cycles[1].dig_pose must be an object"),
    (("cycles", 0, "dig_pose", "theta_deg"), "x", "cycles[0].dig_pose.theta_deg must be a "
     "finite number, got 'x'"),
    (("cycles", 0, "predicted", "vturn2", "W_J"), float("nan"), "must be a finite number, "
     "got nan"),
    (("cycles", 1, "predictions_requested"), 1.5, "cycles[1].predictions_requested must be "
     "an integer ≥ 0"),
    (("objective", "executed"), "48", "objective.executed must be a finite number, got '48'"),
    (("objective", "predicted"), float("nan"), "objective.predicted must be a finite number"),
    (("totals", "executed", "load", "T_s"), "x",
     "totals.executed.load.T_s must be a finite number, got 'x'"),
    (("totals", "predicted", "total"), KeyError, "totals.predicted.total must be an object"),
    (("closed_loop",), "false", "closed_loop must be true or false, got 'false'"),
    (("depth",), "4", "depth must be an integer ≥ 1, got '4'"),
    (("depth",), True, "depth must be an integer ≥ 1, got True"),
    (("depth",), 0, "depth must be an integer ≥ 1, got 0"),
    (("strategy",), "bogus", "strategy must be one of nominal, max-loading, greedy, tree"),
    (("scenario", "weights"), [2, 1], "scenario.weights must be a list of 3 finite numbers"),
    (("scenario", "receiver", "x_m"), float("inf"), "scenario.receiver.x_m must be a finite"),
    (("scenario", "region", "x_min"), 99.0, "scenario.region: dig region is empty"),
    (("predictions", "requested"), -1, "predictions.requested must be an integer ≥ 0"),
    (("predictions", "computed"), None, "predictions.computed must be an integer ≥ 0"),
])
def test_a_malformed_record_is_an_input_error_naming_file_and_key(copy, tmp_path, capsys,
                                                                  keys, value, message):
    _edit(copy / GREEDY, lambda r: _set(r, keys, value))
    out = tmp_path / "r"
    with pytest.raises(InputError) as err:
        write_report(copy, out)
    assert str(err.value).startswith(f"{copy / GREEDY}: ")
    assert message in str(err.value)
    assert not out.exists()  # nothing written before the checks pass
    assert main(["report", str(copy), "--out", str(out)]) == 2
    assert "wlplan report: error: " in capsys.readouterr().err


@pytest.mark.parametrize(("keys", "value", "message"), [
    (("total_wall_clock_s",), "x", "total_wall_clock_s must be a finite number, got 'x'"),
    (("wall_clock_s",), KeyError, "wall_clock_s must be a finite number, got nothing"),
    (("wall_clock_s",), float("nan"), "wall_clock_s must be a finite number, got nan"),
    (("previous_runs",), "abc", "previous_runs must be a list of objects"),
    (("previous_runs",), [{"wall_clock_s": "y"}], "previous_runs[0].wall_clock_s must be a "
     "finite number, got 'y'"),
    (("machine",), "x", "machine must be an object"),
    (("machine", "memory_gib"), "big", "machine.memory_gib must be a finite number or null"),
    (("machine", "python"), KeyError, "machine.python must be a string"),
    (("searches",), 3, "searches must be a list, got 3"),
    (("reused_searches",), "1", "reused_searches must be an integer ≥ 0, got '1'"),
    (("interrupted",), "no", "interrupted must be true or false, got 'no'"),
])
def test_a_malformed_job_summary_is_an_input_error(copy, tmp_path, keys, value, message):
    _edit(copy / "job.json", lambda j: _set(j, keys, value))
    with pytest.raises(InputError, match=re.escape(f"{copy / 'job.json'}: {message}")):
        write_report(copy, tmp_path / "r")
    assert not (tmp_path / "r").exists()


@pytest.mark.usefixtures("unrendered_figures")
def test_unknown_memory_is_fine(copy, tmp_path):
    _edit(copy / "job.json", lambda j: _set(j, ("machine", "memory_gib"), None))
    assert "Machine: " in write_report(copy, tmp_path / "r").read_text()


@pytest.mark.usefixtures("unrendered_figures")
def test_an_error_building_the_report_names_the_folder(copy, tmp_path, monkeypatch):
    def broken(recs):
        raise KeyError("vturn3")

    monkeypatch.setattr(report_mod, "depth_sweep", broken)
    with pytest.raises(InputError, match=re.escape(f"{copy}: ") + ".*KeyError: 'vturn3'"):
        write_report(copy, tmp_path / "r")


def _calls(monkeypatch, name):
    from wlplan.engine import plots

    calls, real = [], getattr(plots, name)

    def spy(*args, **kw):
        calls.append((args, kw))
        return real(*args, **kw)

    monkeypatch.setattr(plots, name, spy)
    return calls


@pytest.mark.usefixtures("unrendered_figures")
def test_figures_use_the_records_receiver_and_region(copy, tmp_path, monkeypatch):
    def move(r):
        r["scenario"]["receiver"] = {"x_m": -10.0, "y_m": -2.0, "theta_deg": 45.0}
        r["scenario"]["region"] = {"x_min": -4.0, "x_max": 7.0, "y_min": 0.5, "y_max": 5.0}

    for p in (copy / "seed-0/N2").glob("*/results.json"):
        _edit(p, move)
    _edit(copy / "seed-0/N2/tree-d4/results.json",
          lambda r: [r["scenario"].pop(k) for k in ("receiver", "region")])
    pairs, seqs = _calls(monkeypatch, "plot_pile_pair"), _calls(monkeypatch, "plot_dig_sequence")
    write_report(copy, tmp_path / "r")
    assert pairs and all(kw["region"] == Region(-4.0, 7.0, 0.5, 5.0) for _, kw in pairs)
    assert pairs[0][1]["receiver"] == pytest.approx((-10.0, -2.0, math.pi / 4))
    d1, d4 = seqs  # d = 1 from a moved record, d = 4 from one without them
    assert d1[1]["region"] == Region(-4.0, 7.0, 0.5, 5.0)
    assert d4[1]["region"] == DIG_REGION and d4[1]["receiver"] == RECEIVER_POSE


def test_fig3_shows_predicted_and_executed_after_the_last_loading(study, tmp_path,
                                                                  monkeypatch):
    import zarr

    pairs = _calls(monkeypatch, "plot_pile_pair")
    text = write_report(study, tmp_path / "r").read_text()
    assert "Pile after 2 loadings, greedy: predicted (left) and executed (right) (the search " \
           "has 2 loadings)" in text
    store = zarr.open_group(str(study / "seed-0/N2/greedy-d1/piles.zarr"), mode="r")
    (left, right, path), kw = next(c for c in pairs if c[0][2].name == "after5_greedy.png")
    assert "after 2 loadings, greedy" in kw["title"]
    assert kw["titles"][0].startswith("predicted") and kw["titles"][1].startswith("executed")
    np.testing.assert_array_equal(left.z, store["predicted"][2])
    np.testing.assert_array_equal(right.z, store["executed"][2])


@pytest.mark.usefixtures("unrendered_figures")
def test_missing_inputs_are_named_not_skipped(copy, tmp_path):
    (copy / "job.json").unlink()
    shutil.rmtree(copy / "seed-0/N2/nominal-d1/piles.zarr")
    text = write_report(copy, tmp_path / "r").read_text()
    assert "No job.json under" in text and "wall-clock was not recorded" in text
    assert "Machine:" not in text and "0.0 s for" not in text
    assert "No piles.zarr beside the nominal search of pile seed-0, so its Fig. 3 is not " \
           "drawn: run the job with plots = true or save_piles = true" in text
    for p in copy.rglob("piles.zarr"):
        shutil.rmtree(p)
    text = write_report(copy, tmp_path / "r").read_text()
    for d in (1, 4):
        assert f"No d = {d} search of pile seed-0 at N = 2 with a stored pile" in text
    assert not list((tmp_path / "r/figures").glob("dig_sequence_*.png"))


@pytest.mark.usefixtures("unrendered_figures")
def test_table2_without_baselines_says_so(copy, tmp_path):
    for p in copy.rglob("results.json"):
        _edit(p, lambda r: r["scenario"].update(weights=[2.0, 1.0, 4.0]))
    text = write_report(copy, tmp_path / "r").read_text()
    assert "No open-loop baseline record (nominal, max-loading, greedy) with w = [2, 1, 1] at " \
           "N = 2, so Table 2 is not drawn." in text
    assert "| strategy | | load M" not in text and "Figs. 3 and 4 are not drawn" in text


def test_stale_figures_are_removed_and_nothing_else(study, tmp_path):
    out = tmp_path / "r"
    (out / "figures").mkdir(parents=True)
    for name in ("figures/after5_max-loading.png", "figures/notes.txt", "cover.png"):
        (out / name).write_bytes(b"old")
    text = write_report(study, out).read_text()
    pngs = {p.name for p in (out / "figures").glob("*.png")}
    assert pngs == set(re.findall(r"\(figures/([^)]+\.png)\)", text))
    assert "after5_max-loading.png" not in pngs
    assert (out / "figures/notes.txt").exists() and (out / "cover.png").exists()


def _figures(monkeypatch):
    figs, real = [], matplotlib.figure.Figure.savefig

    def keep(self, *args, **kw):
        figs.append(self)
        return real(self, *args, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return figs


def test_figure_readability(study, tmp_path, monkeypatch):
    from wlplan.engine.plots import _label_spots, plot_dig_sequence, plot_subtasks
    from wlplan.models.heightfield import Heightfield

    figs = _figures(monkeypatch)
    rec = SearchRecord.read(study / GREEDY)
    plot_subtasks(rec, tmp_path / "cycles.png")
    fig = figs.pop()
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
    legend_top = fig.legends[0].get_window_extent().y1
    axes_bottom = min(ax.get_tightbbox().y0 for ax in fig.axes)  # with the x label
    assert 0 <= axes_bottom - legend_top < 30  # px: below the axes, no empty band between

    poses = np.array([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.1, 1.1, 0.0], [1.0, 0.9, 0.0],
                      [4.0, 2.0, 1.0]])
    assert [c for _, _, c in _label_spots(poses, 0.5)] == [[1], [2, 3, 4], [5]]
    rec = replace(rec, cycles=tuple(replace(rec.cycles[0], dig_pose=Pose(x, y, 0.0))
                                    for x, y, _ in poses))
    hf = Heightfield(np.zeros((20, 40)), (-16.0, -6.0), 0.8)
    plot_dig_sequence(hf, rec, tmp_path / "seq.png", region=DIG_REGION, receiver=RECEIVER_POSE)
    ax = figs.pop().axes[0]
    assert {"2,3,4", "1", "5"} <= {t.get_text() for t in ax.texts}
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["dig region",
                                                                   "receiver (dump)"]

    recs = report_mod.load_records(study)
    report_mod._fig_depth(recs, report_mod.depth_sweep(recs), tmp_path / "depth.png")
    ax = figs.pop().axes[0]
    assert ax.get_ylabel().startswith("gain over d = 1") and ax.get_title() == "N = 2"
    assert {line.get_label() for line in ax.get_lines()} >= {"executed", "predicted"}



def test_bars_drawn_as_one_collection_have_the_pixels_of_ax_bar():
    import io

    import matplotlib.pyplot as plt
    from PIL import Image
    from wlplan.engine.plots import _bars

    x = np.arange(1, 16)
    heights = np.random.default_rng(0).uniform(0.0, 2.0, (2, 3, len(x)))
    pngs = []
    for way in ("ax.bar", "_bars"):
        fig, ax = plt.subplots(figsize=(5, 3), dpi=110)
        for off, hatch, series in ((-0.2, None, heights[0]), (0.2, "//", heights[1])):
            bottom = np.zeros(len(x))
            for col, v in zip(("tab:brown", "tab:orange", "0.6"), series, strict=True):
                if way == "ax.bar":
                    ax.bar(x + off, v, 0.38, bottom=bottom, color=col, hatch=hatch or "",
                           ec="k", lw=0.3, label=col)
                else:
                    ax.add_collection(_bars(x + off, v, bottom, 0.38, color=col, hatch=hatch,
                                            label=col))
                bottom = bottom + v
        ax.autoscale_view()
        ax.legend()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        pngs.append(np.asarray(Image.open(buf)))
    assert pngs[0].shape == pngs[1].shape
    assert np.array_equal(pngs[0], pngs[1])  # the axes' limits and the legend's patches too
