import math
from pathlib import Path

import numpy as np
import pytest
import torch
from wlplan.models.dataset import DatasetSpec, generate, load, sample_episode
from wlplan.models.errors import InputError
from wlplan.models.listup import listup
from wlplan.models.neural import NeuralWorldModel
from wlplan.models.pile import reference_pile
from wlplan.models.repose import max_slope
from wlplan.models.training import TrainConfig, accuracy, split_by_pile, train
from wlplan.models.world_model import WorldModel

TAN_REPOSE = math.tan(math.radians(32.0))


@pytest.fixture(scope="module")
def model():
    return NeuralWorldModel.load()


@pytest.fixture(scope="module")
def pile():
    return reference_pile(3)


def test_shipped_model_is_a_world_model(model):
    assert isinstance(model, WorldModel)
    assert model.identity == NeuralWorldModel.load().identity
    assert model.identity.startswith("neural-")


def test_the_shipped_model_by_handle_is_the_shipped_model(model, pile):
    """A coordinator names the shipped model by its identity, hashed from the files
    without torch (models.neural_files); a worker loads it from its own installation
    and refuses weights other than the ones named."""
    import pickle

    from wlplan.models.neural_files import NeuralModelHandle, model_identity

    handle = pickle.loads(pickle.dumps(NeuralModelHandle.shipped()))
    assert handle.identity == model_identity() == model.identity
    poses = listup(pile)[:2]
    a, b = model.plan_loads([pile] * 2, poses), handle.load().plan_loads([pile] * 2, poses)
    assert np.array_equal(a.a_load, b.a_load) and np.array_equal(a.mass, b.mass)
    with pytest.raises(RuntimeError, match="neural-0000000000000000.*same wlplan"):
        NeuralModelHandle("neural-0000000000000000").load()
    with pytest.raises(InputError, match="cannot read the world model's weights"):
        model_identity(Path("/nonexistent-weights"))


def test_model_travels_by_pickle_and_plans_alike(model, pile):
    """Ray sends the model to its workers pickled: the networks go, the inference copies
    are rebuilt on arrival, and the copy plans and expands bit for bit as the original."""
    import pickle

    poses = listup(pile)[:4]
    copy = pickle.loads(pickle.dumps(model))
    assert copy.identity == model.identity
    a, b = model.plan_loads([pile] * 4, poses), copy.plan_loads([pile] * 4, poses)
    assert np.array_equal(a.a_load, b.a_load) and np.array_equal(a.mass, b.mass)
    (x,), (y,) = (m.expand([pile], poses[:1], a.a_load[:1]) for m in (model, copy))
    assert np.array_equal(x.z, y.z)


def test_plan_loads_batched_equals_one_at_a_time(model, pile):
    poses = listup(pile)[:5]
    batch = model.plan_loads([pile] * len(poses), poses)
    assert ((batch.a_load >= 0) & (batch.a_load <= 1)).all()
    for i, p in enumerate(poses):
        one = model.plan_loads([pile], p[None])
        assert np.allclose(one.a_load[0], batch.a_load[i], atol=1e-5)
        assert one.mass[0] == pytest.approx(batch.mass[i], rel=1e-5)
    again = model.predict_loads([pile] * len(poses), poses, batch.a_load)
    assert np.allclose(again.mass, batch.mass, rtol=1e-4)


def test_expand_stays_at_repose_and_changes_only_near_the_dig(model, pile):
    pose = listup(pile)[2]
    (new,) = model.expand([pile], pose[None], np.array([[0.5, 0.5, 0.5, 0.5]]))
    assert max_slope(new.z, cell=new.cell).max() <= TAN_REPOSE + 0.1
    x, y = new.cell_centres()
    far = np.hypot(x[None, :] - pose[0], y[:, None] - pose[1]) > 7.0
    assert np.array_equal(new.z[far], pile.z[far])
    assert 0.5 < pile.volume() - new.volume() < 4.5  # about one bucket (≤ 3 m³ heaped)


def test_expand_removes_the_soil_psi_loads(model, pile):
    # Φ–ψ mass balance: the window loses ψ's M / ρ (up to the bounded rescale)
    from wlplan.models.machine import SOIL_DENSITY
    from wlplan.models.window import PHI_WINDOW, cutout

    poses = listup(pile)[:6]
    a = np.tile([0.6, 0.3, 0.5, 0.7], (len(poses), 1))
    mass = model.predict_loads([pile] * len(poses), poses, a).mass
    new = model.expand([pile] * len(poses), poses, a)
    area = PHI_WINDOW.cell**2
    for hf, p, m in zip(new, poses, mass, strict=True):
        # the repose pass after the balance may move a little soil across the window's edge
        removed = (cutout(pile, p, PHI_WINDOW).sum() - cutout(hf, p, PHI_WINDOW).sum()) * area
        assert removed == pytest.approx(m / SOIL_DENSITY, rel=0.05)


@pytest.mark.parametrize("call", ["plan", "predict", "expand"])
def test_bad_input_is_an_input_error(model, pile, call):
    poses = listup(pile)[:2]
    with pytest.raises(InputError):
        if call == "plan":
            model.plan_loads([pile], poses)
        elif call == "predict":
            model.predict_loads([pile] * 2, poses, np.full((2, 4), 1.5))
        else:
            model.expand([pile] * 2, poses[:, :2], np.zeros((2, 4)))


def test_missing_weights_are_an_input_error(tmp_path):
    with pytest.raises(InputError, match="not found"):
        NeuralWorldModel.load(tmp_path)


def test_shipped_weights_pass_an_accuracy_floor(model):
    # 40 fresh loadings on piles no training run uses; floors looser than the card.
    parts = [sample_episode(2_000_000 + k, rng_seed=7, n=10) for k in range(4)]
    d = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    acc = accuracy(model.phi, model.psi, d)
    assert max(acc["psi_rel_error"].values()) <= 0.10
    assert acc["phi_rel_error_window_volume"] <= 0.05
    assert acc["phi_rel_error_removed_volume"] <= 0.15
    # the balance with an exact ψ: the window made to lose the executed M / ρ misses the
    # volume it really loses by the ceiling figure; on fresh faces by the spill behind the
    # dig point alone (the window loses M / ρ and that spill, a few per cent)
    from wlplan.models.machine import SOIL_DENSITY
    from wlplan.models.mass_balance import balance_removal
    from wlplan.models.training import relative_error
    from wlplan.models.window import PHI_WINDOW

    area = PHI_WINDOW.cell ** 2
    before, true_after = d["h_phi"], d["h_phi_after"]
    exact = balance_removal(before, true_after, d["mtw"][:, 0] / SOIL_DENSITY,
                            cell=PHI_WINDOW.cell)
    rem_true = (before - true_after).sum((1, 2)) * area
    missed = relative_error((before - exact).sum((1, 2)) * area, rem_true)
    assert abs(acc["phi_balance_ceiling_rel_error_removed_volume"] - missed) < 0.01
    fresh = d["step"] == 0
    bucket = d["mtw"][fresh, 0] / SOIL_DENSITY
    assert fresh.any() and (rem_true[fresh] >= bucket * (1 - 1e-3)).all()
    assert relative_error(bucket, rem_true[fresh]) < 0.05


def test_split_is_by_pile():
    piles = np.repeat(np.arange(20), 5)
    m = split_by_pile(piles, seed=0, val=0.2, test=0.2)
    sets = [set(piles[m[k]]) for k in ("train", "val", "test")]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    assert sum(len(s) for s in sets) == 20
    with pytest.raises(InputError):
        split_by_pile(np.zeros(10), seed=0, val=0.1, test=0.1)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "tiny.zarr"
    generate(path, DatasetSpec(samples=120, seed=1, per_pile=20), workers=2, progress=False)
    return path


def test_training_lowers_validation_loss(tiny_data, tmp_path):
    torch.manual_seed(0)
    cfg = TrainConfig(data=str(tiny_data), out=str(tmp_path / "w"), seed=0, epochs_psi=3,
                      epochs_phi=2, batch=32, val_fraction=0.2, test_fraction=0.2)
    report = train(cfg, log=lambda s: None)
    for net in ("psi", "phi"):
        hist = report["fit"][net]["val_loss"]
        assert min(hist[1:]) < hist[0]
    trained = NeuralWorldModel.load(tmp_path / "w")
    assert trained.identity != NeuralWorldModel.load().identity


def test_dataset_resumes_after_an_interruption(tiny_data, tmp_path):
    import zarr

    path = tmp_path / "resume.zarr"
    spec = DatasetSpec(samples=30, seed=1, per_pile=10)
    assert generate(path, spec, workers=1, progress=False) == 3
    full = load(path)
    g = zarr.open_group(str(path), mode="a")
    g["done"][1] = False  # as if killed while writing pile 1
    g["h_phi"][10:20] = 0.0
    with pytest.raises(InputError, match="incomplete"):
        load(path)
    assert generate(path, spec, workers=1, progress=False) == 1
    again = load(path)
    assert all(np.array_equal(full[k], again[k]) for k in full)
    with pytest.raises(InputError, match="different dataset"):
        generate(path, DatasetSpec(samples=40, seed=1, per_pile=10), workers=1, progress=False)


def test_dataset_holds_chained_loadings(tiny_data):
    d = load(tiny_data)
    assert len(d["a_load"]) == 120 and len(np.unique(d["pile"])) == 6
    assert (d["pile"] >= 100).all() and ((d["a_load"] >= 0) & (d["a_load"] <= 1)).all()
    # four poses per pile (20 samples at 5 actions), the first a fresh face, the others
    # up to 29 loadings deep into the pile's chain; each pose loaded with 5 actions
    keys = d["pile"] * 1000 + d["step"]
    assert len(np.unique(keys)) == 24 and (np.unique(keys, return_counts=True)[1] == 5).all()
    assert (d["step"][::20] == 0).all() and 0 < d["step"].max() <= 29
    first = d["a_load"][::5]  # every pose starts from the initial guess
    assert np.allclose(first, [1.0, 0.0, 0.5, 0.5])
    removed = (d["h_phi"] - d["h_phi_after"]).sum((1, 2)) * 0.01
    # the window holds the dig: at a fresh face it loses what the bucket holds and the
    # spill that lands behind the dig point, outside it (a few per cent); a deep cut into
    # a dug face can reach past its far edge
    over = (removed * 1727.0 - d["mtw"][:, 0]) / np.maximum(d["mtw"][:, 0], 100.0)
    fresh = over[d["step"] == 0]
    assert fresh.min() > -1e-3 and fresh.max() < 0.05 and np.median(np.abs(over)) < 0.15
