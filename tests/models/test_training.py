"""Weights folders: atomic saves, reproducible identities, bad configs and malformed files."""

import json
import os
import shutil

import pytest
import torch
import wlplan.models.training as training
from wlplan.engine.cli import main
from wlplan.models.dataset import DatasetSpec, generate
from wlplan.models.errors import InputError
from wlplan.models.neural import NeuralWorldModel
from wlplan.models.training import TrainConfig, load_networks, save, train

SHIPPED_IDENTITY = "neural-8cd675b1474e0f73"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "t.zarr"
    generate(path, DatasetSpec(samples=6, seed=0, per_pile=2), workers=1, progress=False)
    return path


def _cfg(data, out, **kw):
    return TrainConfig(data=str(data), out=str(out), epochs_psi=1, epochs_phi=1, **kw)


@pytest.fixture(scope="module")
def weights(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("w") / "w"
    train(_cfg(data, out), log=lambda s: None)
    return out


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_shipped_identity_is_unchanged():
    assert NeuralWorldModel.load().identity == SHIPPED_IDENTITY


def test_same_seed_gives_the_same_identity(data, weights, tmp_path):
    out = tmp_path / "again"
    train(_cfg(data, out), log=lambda s: None)
    assert (out / "world_model.json").read_bytes() == (weights / "world_model.json").read_bytes()
    assert NeuralWorldModel.load(out).identity == NeuralWorldModel.load(weights).identity
    log = json.loads((out / "train_log.json").read_text())
    assert log["out"] == str(out) and set(log["seconds"]) == {"psi", "phi"}
    text = (out / "world_model.json").read_text()
    assert str(out) not in text and "seconds" not in text


def test_phi_is_trained_the_same_whatever_psis_settings(data, weights, tmp_path):
    from wlplan.models.networks import PsiConfig

    out = tmp_path / "small-psi"
    train(_cfg(data, out, psi=PsiConfig(hidden=16)), log=lambda s: None)
    phi, psi = (torch.load(out / f, weights_only=True) for f in ("phi.pt", "psi.pt"))
    phi0, psi0 = (torch.load(weights / f, weights_only=True) for f in ("phi.pt", "psi.pt"))
    assert phi.keys() == phi0.keys() and all(torch.equal(phi[k], phi0[k]) for k in phi)
    assert psi["mlp.0.weight"].shape != psi0["mlp.0.weight"].shape


def test_a_failed_save_leaves_the_old_folder(weights, tmp_path, monkeypatch):
    out = tmp_path / "w"
    shutil.copytree(weights, out)
    before = _snapshot(out)
    phi, psi, cfg = load_networks(out)
    real, calls = torch.save, []

    def failing_save(obj, f):
        calls.append(f)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real(obj, f)

    monkeypatch.setattr(torch, "save", failing_save)
    torch.nn.init.zeros_(next(phi.parameters()))  # a new phi.pt, were it written in place
    with pytest.raises(OSError, match="No space"):
        save(out, phi, psi, cfg["report"])
    assert _snapshot(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["w"]  # no temp or set-aside folder left


def test_save_replaces_the_folder_whole(weights, tmp_path):
    out = tmp_path / "w"
    shutil.copytree(weights, out)
    phi, psi, cfg = load_networks(weights)
    save(out, phi, psi, cfg["report"])  # no log: the old train_log.json must not survive
    assert sorted(p.name for p in out.iterdir()) == ["phi.pt", "psi.pt", "world_model.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["w"]


@pytest.mark.parametrize("kind", ["foreign file", "under a file", "unwritable"])
def test_out_is_checked_before_training(data, tmp_path, monkeypatch, kind):
    if kind == "foreign file":
        out = tmp_path / "w"
        out.mkdir()
        (out / "notes.txt").write_text("precious")
        match = r"holds files that are not weights \(notes.txt\)"
    elif kind == "under a file":
        (tmp_path / "f").write_text("precious")
        out = tmp_path / "f" / "w"
        match = "exists and is not a folder"
    else:
        if not os.path.isdir("/sys/kernel"):
            pytest.skip("needs Linux sysfs")
        out = "/sys/kernel/wlplan-w"
        match = "cannot write in /sys/kernel"

    def no_training(*a, **k):
        raise AssertionError("trained before checking --out")

    monkeypatch.setattr(training, "_fit", no_training)
    before = {p.name: p.read_bytes() if p.is_file() else _snapshot(p) for p in tmp_path.iterdir()}
    with pytest.raises(InputError, match=match):
        train(_cfg(data, out), log=lambda s: None)
    assert {p.name: p.read_bytes() if p.is_file() else _snapshot(p)
            for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("kw, match", [
    ({"lr": float("inf")}, "lr must be positive and finite"),
    ({"lr": float("nan")}, "lr must be positive and finite"),
    ({"volume_weight": float("nan")}, "volume_weight"),
    ({"seed": -1}, "seed must be non-negative"),
])
def test_bad_train_config_is_refused(kw, match):
    with pytest.raises(InputError, match=match):
        TrainConfig(data="d.zarr", out="w", **kw)


def test_diverging_training_is_an_error_and_writes_nothing(data, tmp_path):
    with pytest.raises(InputError, match="psi training diverged"):
        train(_cfg(data, tmp_path / "w", lr=1e30), log=lambda s: None)
    assert not (tmp_path / "w").exists()


def test_cli_refuses_an_infinite_lr(data, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(data), "--out", str(tmp_path / "w"), "--lr", "inf"])
    assert exc.value.code == 2 and "must be finite" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "w"), "--seed", "-1",
                 "--quiet"]) == 2
    assert "seed must be non-negative" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()


def _break(folder, how):
    if how == "bad json":
        (folder / "world_model.json").write_text("{")
    elif how == "junk pt":
        (folder / "phi.pt").write_bytes(b"junk")
    elif how == "unknown key":
        cfg = json.loads((folder / "world_model.json").read_text())
        cfg["phi"]["extra"] = 1
        (folder / "world_model.json").write_text(json.dumps(cfg))
    elif how == "swapped":
        shutil.copy(folder / "psi.pt", folder / "phi.pt")
    elif how == "nan weights":
        state = torch.load(folder / "psi.pt", weights_only=True)
        next(iter(state.values())).fill_(float("nan"))
        torch.save(state, folder / "psi.pt")
    elif how == "folder":
        (folder / "psi.pt").unlink()
        (folder / "psi.pt").mkdir()
    elif how == "other windows":
        cfg = json.loads((folder / "world_model.json").read_text())
        cfg["report"]["dataset"]["windows"]["phi"] = [52, 5.2, 0.8]
        (folder / "world_model.json").write_text(json.dumps(cfg))


BROKEN = {"bad json": "world_model.json: not a readable JSON file",
          "junk pt": "phi.pt: not a valid phi state dict",
          "unknown key": "world_model.json: not a valid phi config .*extra",
          "swapped": "phi.pt: not a valid phi state dict .*Missing key",
          "nan weights": "psi.pt: holds NaN or inf weights",
          "folder": "psi.pt: not a valid psi state dict",
          "other windows": r"trained on windows .*0\.8.* retrain it with `wlplan train`"}


@pytest.mark.parametrize("how", BROKEN)
def test_malformed_weights_are_an_input_error(weights, tmp_path, how):
    folder = tmp_path / "w"
    shutil.copytree(weights, folder)
    _break(folder, how)
    with pytest.raises(InputError, match=BROKEN[how]) as exc:
        NeuralWorldModel.load(folder)
    assert "\n" not in str(exc.value)


def test_eval_model_test_split_reads_the_config_safely(data, weights, tmp_path):
    from wlplan.engine.commands.eval_model import _test_split

    folder = tmp_path / "w"
    shutil.copytree(weights, folder)
    assert len(_test_split(data, folder)["pile"]) == 2  # one test pile of two loadings
    _break(folder, "bad json")
    with pytest.raises(InputError, match="world_model.json: not a readable JSON file"):
        _test_split(data, folder)
    (folder / "world_model.json").write_text('{"report": {"piles": {"test": "x"}}}')
    with pytest.raises(InputError, match="records no test split"):
        _test_split(data, folder)
