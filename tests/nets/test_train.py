"""Training: tiny networks on tiny stamp sets train, resume to the same weights, and refuse wrong stores."""

import json

import numpy as np
import pytest
import torch

from galsurvey.config import TrainingConfig
from galsurvey.errors import InputError, OutputExistsError
from galsurvey.io.stamps import open_stamps
from galsurvey.nets.predict import ModelSet, shipped_model_dir
from galsurvey.nets.train import train
from galsurvey.sim.stamps import simulate_stamps


@pytest.fixture(scope="module")
def tiny_stores(tmp_path_factory):
    base = tmp_path_factory.mktemp("train")
    simulate_stamps(base / "train", 96, seed=11, workers=1, chunk=32, progress=False)
    simulate_stamps(base / "val", 32, seed=12, workers=1, progress=False)
    return base


def test_tiny_cnn_trains_and_loss_falls_and_resumes(tiny_stores, tmp_path):
    config = TrainingConfig(train_store="train", val_store="val", width=8, epochs=4, batch_size=16,
                            learning_rate=3e-3, threads=1, seed=1)
    result = train(config, tmp_path / "model", base_dir=tiny_stores, progress=False)
    history = json.loads(result.card.read_text())["history"]
    assert history[-1]["train_loss"] < history[0]["train_loss"] - 0.2
    with pytest.raises(OutputExistsError, match="pass resume"):
        train(config, tmp_path / "model", base_dir=tiny_stores, progress=False)
    # Stopping after 2 epochs and resuming gives the same weights as the uninterrupted run.
    assert train(config, tmp_path / "again", base_dir=tiny_stores, progress=False, epochs_this_run=2) is None
    assert not (tmp_path / "again" / "model.pt").exists()
    train(config, tmp_path / "again", base_dir=tiny_stores, progress=False, resume=True)
    a = torch.load(tmp_path / "model" / "model.pt")
    b = torch.load(tmp_path / "again" / "model.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_training_refuses_wrong_store(tiny_stores, tmp_path):
    with pytest.raises(InputError, match="not a Zarr stamp store"):
        train(TrainingConfig(train_store="nowhere", val_store="val"), tmp_path / "m", base_dir=tiny_stores,
              progress=False)


def test_tiny_bulge_disk_cnn_with_class_head_trains_and_predicts(mixed_stores, tmp_path):
    config = TrainingConfig(task="bulge_disk", train_store="bd", val_store="bd_val",
                            class_train_stores=("star", "sersic"), class_val_stores=("star_val", "sersic_val"),
                            width=8, epochs=3, batch_size=16, learning_rate=3e-3, threads=1, seed=2)
    result = train(config, tmp_path / "model", base_dir=mixed_stores, progress=False)
    card = json.loads(result.card.read_text())
    assert card["task"] == "bulge_disk" and card["classes"] == ["star", "sersic", "bulge_disk"]
    assert card["architecture_kwargs"]["n_outputs"] == 23 and card["class_temperature"] > 0
    assert [s["model"] for s in card["data"]["class_train"]] == ["star", "sersic"]
    assert card["history"][-1]["train_loss"] < card["history"][0]["train_loss"]
    models = ModelSet.load(None, tmp_path / "model")
    images = np.asarray(open_stamps(mixed_stores / "bd_val").images[:4])
    pred = models.predict(images, pixel_scale_arcsec=0.06)
    probs = np.stack([pred["p_star"], pred["p_sersic"], pred["p_bulge_disk"]], axis=1)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, rtol=1e-6)
    assert set(pred["class"]) <= {"star", "sersic", "bulge_disk"}
    assert {"mag", "bd_mag", "bt", "bulge_mag", "disk_re", "total_re_err"} <= set(pred)
    with pytest.raises(InputError, match="bulge_disk model"):
        ModelSet.load(None, shipped_model_dir("sersic"))
    with pytest.raises(InputError, match="stamps; the bulge_disk CNN trains on bulge-disk"):
        train(TrainingConfig(task="bulge_disk", train_store="star", val_store="bd_val"), tmp_path / "x",
              base_dir=mixed_stores, progress=False)
