"""`gcs-loc train --size tiny`: a seconds-long, seeded run that writes loadable weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gcs_loc.cli import main
from gcs_loc.mission import Predictor
from gcs_loc.prediction import build_predictor, classify_modes
from gcs_loc.prediction.store import load_weights

from .helpers import assert_same_networks, train_tiny12_pair

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("w")
    paths = [out / "a.pt", out / "b.pt", out / "c.pt"]
    for path, seed in zip(paths, (3, 3, 4), strict=True):
        assert main(["train", "--size", "tiny", "--seed", str(seed), "--out", str(path),
                     "--quiet"]) == 0
    return paths


def test_tiny_run_writes_loadable_weights(tiny):
    bundles = load_weights(tiny[0])
    assert bundles.meta["seed"] == 3 and bundles.meta["created_by"] == "gcs-loc train"
    assert bundles.windows == (6, 12) and bundles.meta["size"] == "tiny"
    for member in bundles.members:
        assert 0.0 <= member.meta["val_mode_accuracy"] <= 1.0
    pred = build_predictor(Predictor(method="nn", weights=str(tiny[0]), window=12))
    for w in (6, 12):
        s = pred.predict_samples(np.cumsum(np.ones((w, 2)), 0) * 40, 60.0, 4, 16,
                                 np.random.default_rng(0))
        assert s.shape == (4, 16, 2) and np.all(np.isfinite(s))
        modes = classify_modes(np.zeros((3, w, 2)) + np.arange(w)[None, :, None], 30.0,
                               weights=tiny[0])
        assert modes.shape == (3,) and set(modes) <= {"cv", "ca", "ct"}


def test_training_is_deterministic_under_its_seed(tiny):
    blobs = [torch.load(p, weights_only=True)["members"] for p in tiny]
    for i in (0, 1):
        a, b, c = (m[i]["state"] for m in blobs)
        for key in a:
            for name, tensor in a[key].items():
                assert torch.equal(tensor, b[key][name]), (i, key, name)
        assert any(not torch.equal(a["cnn"][n], c["cnn"][n]) for n in a["cnn"])
        assert blobs[0][i]["spread"] == blobs[1][i]["spread"]


def test_first_member_is_a_single_window_run_from_the_seed(tiny):
    """Member 0 draws from default_rng(seed): the same networks as training that window alone."""
    from gcs_loc.prediction.nn import single_thread
    from gcs_loc.prediction.training import SIZES, train_bundle

    first, second = SIZES["tiny"]
    assert (first.net.window, second.net.window) == (6, 12)
    with single_thread():  # as `gcs-loc train` runs (other thread counts round differently)
        alone = train_bundle(first, 3)
    member = load_weights(tiny[0]).members[0]
    for key, module in alone.modules().items():
        for name, tensor in module.state_dict().items():
            assert torch.equal(tensor, member.modules()[key].state_dict()[name]), (key, name)
    assert member.spread == alone.spread


def test_global_torch_rng_is_untouched(tmp_path):
    torch.manual_seed(123)
    expect = torch.rand(3)
    torch.manual_seed(123)
    assert main(["train", "--size", "tiny", "--out", str(tmp_path / "w.pt"), "--quiet"]) == 0
    assert torch.equal(torch.rand(3), expect)


def test_long_size_mixes_in_mission_noise():
    from gcs_loc.prediction.evaluation import noise_to_step
    from gcs_loc.prediction.training import SIZES, _draw

    assert [s.net.window for s in SIZES["long"]] == [s.net.window for s in SIZES["default"]]
    for size in SIZES["long"]:
        assert size.mission_frac == 0.3
        d = _draw(1000, np.random.default_rng(0), size)
        assert d.fixes_m.shape == (1000, size.net.window, 2)
        ratio = noise_to_step(d)
        assert abs(np.mean(ratio > 0.45) - size.mission_frac) < 0.05  # the default mix is below
    # shipped: the 6-fix member without (it is the version 1 network), the 12-fix one with
    assert [s.mission_frac for s in SIZES["default"]] == [0.0, 0.3]


def test_unwritable_output_is_an_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["train", "--size", "tiny", "--out", str(blocker / "w.pt"), "--quiet"])
    assert rc != 0
    assert "error" in capsys.readouterr().err


def test_cnn_ensemble_leaves_the_first_cnn_and_the_grus_as_without_it():
    """More CNNs in a member (cnn_members > 1) add networks; the others train exactly as before."""
    from gcs_loc.prediction.networks import ModeCnnEnsemble

    two, one = train_tiny12_pair(5, cnn_members=1)
    assert two.cfg.cnn_members == 2
    assert isinstance(two.cnn, ModeCnnEnsemble) and len(two.cnns) == 2 and len(one.cnns) == 1
    assert_same_networks([(two.cnns[0], one.cnn), (two.single, one.single),
                          *zip(two.rnns, one.rnns, strict=True)])
    second = two.cnns[1].state_dict()
    assert any(not torch.equal(t, second[n]) for n, t in one.cnn.state_dict().items())
    acc = two.meta["val_mode_accuracy_per_cnn"]
    assert len(acc) == 2 and all(0.0 <= a <= 1.0 for a in acc)
    assert one.meta["val_mode_accuracy_per_cnn"] == [one.meta["val_mode_accuracy"]]


@pytest.mark.integration
def test_members_trained_in_parallel_are_those_trained_one_after_the_other():
    """Worker processes (``gcs-loc train``'s default, ``--jobs``) change nothing."""
    from gcs_loc.cli.train import train_members_parallel
    from gcs_loc.prediction.nn import single_thread
    from gcs_loc.prediction.training import SIZES, train_members

    seen: list[tuple[int, int]] = []
    with single_thread():  # as gcs-loc train and its workers (float sums depend on threads)
        one = train_members(SIZES["tiny"], 4)
    two = train_members_parallel(SIZES["tiny"], 4, 2, lambda d, t, _: seen.append((d, t)))
    assert two.meta["jobs"] == 2 and one.meta["jobs"] == 1
    assert seen and seen[-1][0] == seen[-1][1]  # progress reached the total
    assert all(a <= b for (a, _), (b, _) in zip(seen[:-1], seen[1:], strict=True))  # no going back
    for m1, m2 in zip(one.members, two.members, strict=True):
        assert m1.cfg == m2.cfg and m1.spread == m2.spread
        s1, s2 = m1.modules(), m2.modules()
        assert s1.keys() == s2.keys()
        assert_same_networks((s1[key], s2[key]) for key in s1)
