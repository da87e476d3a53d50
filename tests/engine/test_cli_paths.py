"""Path and number arguments argparse would misread: empty paths, --plot names that
cannot be written as given, negative numbers with exponents."""

import argparse
from pathlib import Path

import pytest
from wlplan.engine.cli import _os_error, build_parser, main
from wlplan.models.errors import InputError


@pytest.mark.parametrize("argv, option", [
    (["run", "job.toml", "--out", ""], "--out"),
    (["run", "job.toml", "--out", "out", "--cache", ""], "--cache"),
    (["run", "job.toml", "--out="], "--out"),
    (["demo", "--out", ""], "--out"),
    (["plan", "--cache-dir", ""], "--cache-dir"),
    (["cache", ""], "path"),
])
def test_an_empty_path_is_refused_and_nothing_is_written(argv, option, tmp_path, monkeypatch,
                                                         capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "job.toml").write_text('model = "oracle"\nhorizon = 1\n')
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {option}: empty path" in err and "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir()] == ["job.toml"]


def test_paths_still_parse_as_paths_and_check_out_dir_refuses_an_empty_string(tmp_path):
    from wlplan.engine.commands._args import check_out_dir

    assert build_parser().parse_args(["cache", "."]).path == Path(".")
    assert build_parser().parse_args(["run", "j.toml", "--out", "o"]).out == Path("o")
    with pytest.raises(InputError, match="--cache: empty path"):
        check_out_dir("", "--cache")
    check_out_dir(str(tmp_path))  # a real folder given as a string is fine


@pytest.mark.parametrize("command", ["vturn", "simulate"])
def test_negative_numbers_with_exponents_are_values(command):
    args = build_parser().parse_args([command, "--dig", "2", "-.5", "-1e1"])
    assert args.dig == [2.0, -0.5, -10.0]
    args = build_parser().parse_args([command, "--dig", "-2E0", "-1_0", "-1e+1"])
    assert args.dig == [-2.0, -10.0, -10.0]


def test_negative_infinity_is_named_as_not_finite(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["vturn", "--dig", "2", "3", "-inf"])
    assert "must be finite, got '-inf'" in capsys.readouterr().err


@pytest.mark.parametrize("plot, message", [
    (".png", "--plot .png: no file name before .png"),
    ("sub/.PNG", "--plot sub/.PNG: no file name before .png"),
    ("nodir/x.png", "--plot nodir/x.png: folder nodir does not exist"),
    ("x.jpg", "--plot must name a .png file"),
    ("", "--plot must name a .png file"),
    ("sub", "--plot must name a .png file"),
    ("sub/a.png", "--plot sub/a.png is a folder"),
    ("file.txt/x.png", "file.txt exists and is not a folder"),
])
def test_vturn_plot_that_cannot_be_written_is_refused_first(plot, message, tmp_path,
                                                            monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub" / "a.png").mkdir(parents=True)
    (tmp_path / "file.txt").write_text("x")
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    assert main(["vturn", "--dig", "2", "3", "30", "--plot", plot]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wlplan vturn: error: ") and message in err
    assert err.count("\n") == 1
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before


def test_a_failed_write_of_the_plot_names_the_missing_folder():
    args = argparse.Namespace(plot="nodir/x.png", out=None)
    exc = FileNotFoundError(2, "No such file or directory", "nodir/x.png")
    assert _os_error(exc, args) == "cannot write nodir/x.png: folder nodir does not exist"
    # an input that is missing is still reported as one
    exc = FileNotFoundError(2, "No such file or directory", "pile.npy")
    assert _os_error(exc, args) == "file not found: pile.npy"
