"""`gcs-loc train --size tiny`: a seconds-long, seeded run that writes loadable weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gcs_loc.cli import main
from gcs_loc.mission import Predictor
from gcs_loc.prediction import build_predictor, classify_modes
from gcs_loc.prediction.store import load_weights


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("w")
    paths = [out / "a.pt", out / "b.pt", out / "c.pt"]
    for path, seed in zip(paths, (3, 3, 4), strict=True):
        assert main(["train", "--size", "tiny", "--seed", str(seed), "--out", str(path),
                     "--quiet"]) == 0
    return paths


def test_tiny_run_writes_loadable_weights(tiny):
    bundle = load_weights(tiny[0])
    assert bundle.meta["seed"] == 3 and bundle.meta["created_by"] == "gcs-loc train"
    assert 0.0 <= bundle.meta["val_mode_accuracy"] <= 1.0
    pred = build_predictor(Predictor(method="nn", weights=str(tiny[0])))
    s = pred.predict_samples(np.cumsum(np.ones((6, 2)), 0) * 40, 60.0, 4, 16,
                             np.random.default_rng(0))
    assert s.shape == (4, 16, 2) and np.all(np.isfinite(s))
    modes = classify_modes(np.zeros((3, 6, 2)) + np.arange(6)[None, :, None], 30.0,
                           weights=tiny[0])
    assert modes.shape == (3,) and set(modes) <= {"cv", "ca", "ct"}


def test_training_is_deterministic_under_its_seed(tiny):
    a, b, c = (torch.load(p, weights_only=True)["state"] for p in tiny)
    for key in a:
        for name, tensor in a[key].items():
            assert torch.equal(tensor, b[key][name]), (key, name)
    assert any(not torch.equal(a["cnn"][n], c["cnn"][n]) for n in a["cnn"])


def test_global_torch_rng_is_untouched(tmp_path):
    torch.manual_seed(123)
    expect = torch.rand(3)
    torch.manual_seed(123)
    assert main(["train", "--size", "tiny", "--out", str(tmp_path / "w.pt"), "--quiet"]) == 0
    assert torch.equal(torch.rand(3), expect)


def test_long_size_mixes_in_mission_noise():
    from dataclasses import replace

    from gcs_loc.prediction.evaluation import noise_to_step
    from gcs_loc.prediction.training import SIZES, _draw

    size = replace(SIZES["long"], n_train=2000)
    assert size.net.window == 12
    d = _draw(1000, np.random.default_rng(0), size)
    assert d.fixes_m.shape == (1000, 12, 2)
    ratio = noise_to_step(d)
    assert abs(np.mean(ratio > 0.45) - size.mission_frac) < 0.05  # the default mix is below


def test_unwritable_output_is_an_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["train", "--size", "tiny", "--out", str(blocker / "w.pt"), "--quiet"])
    assert rc != 0
    assert "error" in capsys.readouterr().err
