"""Weights files: the shipped default loads; anything else is refused with WeightsError."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gcs_loc.errors import WeightsError
from gcs_loc.mission import Predictor
from gcs_loc.prediction import build_predictor, default_weights_path
from gcs_loc.prediction.networks import ARCH
from gcs_loc.prediction.nn import NnPredictor
from gcs_loc.prediction.store import FORMAT, VERSION, load_weights, save_weights


def _blob():
    return torch.load(default_weights_path(), map_location="cpu", weights_only=True)


def test_shipped_weights_are_small_and_complete():
    path = default_weights_path()
    assert path.is_file() and path.stat().st_size < 2_000_000
    blob = _blob()
    assert (blob["format"], blob["version"], blob["arch"]) == (FORMAT, VERSION, ARCH)
    assert blob["meta"]["created_by"] == "gcs-loc train" and blob["meta"]["size"] == "default"
    bundles = load_weights(path)
    assert bundles.windows == (6, 12)
    for member in bundles.members:
        assert member.meta["created_by"] == "gcs-loc train"
        assert member.meta["n_train"] >= 100_000
        assert 0.5 < member.spread["nn"] < 4.0


def test_default_predictor_uses_shipped_weights():
    p = build_predictor(Predictor(method="nn"))
    assert isinstance(p, NnPredictor)
    explicit = build_predictor(Predictor(method="nn", weights=str(default_weights_path())))
    fixes = np.cumsum(np.full((6, 2), 50.0), axis=0)
    a = p.predict_samples(fixes, 60.0, 3, 8, np.random.default_rng(0))
    b = explicit.predict_samples(fixes, 60.0, 3, 8, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("version", VERSION + 1, "version"),
        ("version", 1, "version 1"),
        ("arch", "lstm-something/v9", "architecture"),
        ("format", "someone-elses-weights", "not a gcs-loc"),
    ],
)
def test_other_version_arch_or_format_is_refused(tmp_path, key, value, words):
    blob = _blob()
    blob[key] = value
    path = tmp_path / "w.pt"
    torch.save(blob, path)
    with pytest.raises(WeightsError, match=words):
        load_weights(path)
    with pytest.raises(WeightsError):
        build_predictor(Predictor(method="nn", weights=str(path)))


def test_state_that_does_not_fit_its_config_is_refused(tmp_path):
    path = tmp_path / "w.pt"
    for i in (0, 1):
        blob = _blob()
        blob["members"][i]["config"]["hidden"] = blob["members"][i]["config"]["hidden"] * 2
        torch.save(blob, path)
        with pytest.raises(WeightsError, match="do not fit"):
            load_weights(path)
        blob = _blob()
        del blob["members"][i]["state"]["rnn_ct"]
        torch.save(blob, path)
        with pytest.raises(WeightsError):
            load_weights(path)


@pytest.mark.parametrize("change", ["none", "twice", "horizon", "missing"])
def test_bad_member_lists_are_refused(tmp_path, change):
    blob = _blob()
    if change == "none":
        blob["members"] = []
    elif change == "twice":
        blob["members"] = [blob["members"][0], blob["members"][0]]
    elif change == "horizon":
        blob["members"][1]["config"]["horizon"] = 5
    else:
        del blob["members"]
        blob["state"] = _blob()["members"][0]["state"]  # a version 1 layout under version 2
    path = tmp_path / "w.pt"
    torch.save(blob, path)
    with pytest.raises(WeightsError, match="do not fit"):
        load_weights(path)


def test_saved_weights_load_back_equal(tmp_path):
    bundles = load_weights(default_weights_path())
    path = tmp_path / "copy.pt"
    save_weights(bundles, path)
    again = load_weights(path)
    assert again.windows == bundles.windows and again.meta == bundles.meta
    for a, b in zip(bundles.members, again.members, strict=True):
        assert a.spread == b.spread
        for key, module in a.modules().items():
            for (n1, t1), (n2, t2) in zip(module.state_dict().items(),
                                          b.modules()[key].state_dict().items(), strict=True):
                assert n1 == n2 and torch.equal(t1, t2)


def test_corrupt_truncated_or_missing_files_are_refused(tmp_path):
    raw = default_weights_path().read_bytes()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(raw[: len(raw) // 2])
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    for path in (trunc, junk, tmp_path / "missing.pt", tmp_path):
        with pytest.raises(WeightsError):
            load_weights(path)


def test_pickled_code_is_not_executed(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "payload": Evil()}, path)
    with pytest.raises(WeightsError, match="not a readable"):
        load_weights(path)


def test_window_shorter_than_the_networks_is_refused():
    with pytest.raises(WeightsError, match="window"):
        build_predictor(Predictor(method="nn", window=3))


def test_mission_windows_6_and_12_work_with_the_default_weights():
    from gcs_loc.prediction.data import generate_windows

    p6 = build_predictor(Predictor(method="nn", window=6))
    p12 = build_predictor(Predictor(method="nn", window=12))
    d = generate_windows(1, np.random.default_rng(80), window=15)
    fixes, cov = d.fixes_m[0], d.cov_m2[0]
    for w in (1, 5, 6, 9, 12, 15):
        s = p12.predict_samples(fixes[-w:], 45.0, 4, 16, np.random.default_rng(0),
                                cov_m2=cov[-w:])
        assert s.shape == (4, 16, 2) and np.all(np.isfinite(s))
        assert p12.mode_of(fixes[-w:], 45.0) in ("cv", "ca", "ct")
    # the service keeps the last `window` fixes: a window-6 mission never reaches the 12-fix
    # member, and gives the same samples as before the 12-fix member existed
    a = p6.predict_samples(fixes[-6:], 45.0, 4, 16, np.random.default_rng(0))
    b = p12.predict_samples(fixes[-6:], 45.0, 4, 16, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)


def test_the_12_fix_member_beats_the_6_fix_member_on_12_fixes():
    from gcs_loc.prediction.data import generate_windows
    from gcs_loc.prediction.store import WindowBundles

    bundles = load_weights(default_weights_path())
    both = NnPredictor(bundles, window=12)
    short = NnPredictor(WindowBundles([bundles.members[0]]))
    d = generate_windows(900, np.random.default_rng(81), window=12, horizon=5)
    acc_long = np.mean(both.classify(d.fixes_m, d.dt_s) == d.mode_names())
    acc_short = np.mean(short.classify(d.fixes_m, d.dt_s) == d.mode_names())  # last 6 fixes
    assert acc_long >= 0.95 and acc_long > acc_short + 0.05, (acc_long, acc_short)


def test_cnn_ensemble_members_round_trip_and_a_wrong_count_is_refused(tmp_path):
    from gcs_loc.prediction.networks import ModeCnnEnsemble, NetConfig
    from gcs_loc.prediction.store import NetBundle

    with torch.random.fork_rng():
        torch.manual_seed(0)
        bundle = NetBundle(NetConfig(window=12, cnn_channels=8, hidden=16, cnn_members=2))
    path = tmp_path / "ens.pt"
    save_weights(bundle, path)
    again = load_weights(path).members[0]
    assert isinstance(again.cnn, ModeCnnEnsemble) and again.cfg.cnn_members == 2
    for a, b in zip(bundle.cnns, again.cnns, strict=True):
        for n, t in a.state_dict().items():
            assert torch.equal(t, b.state_dict()[n])
    blob = torch.load(path, weights_only=True)
    for wrong in (1, 3, 0):
        blob["members"][0]["config"]["cnn_members"] = wrong
        torch.save(blob, path)
        with pytest.raises(WeightsError, match="do not fit"):
            load_weights(path)


def test_configs_without_cnn_members_hold_one_cnn(tmp_path):
    """Files written before ``cnn_members`` existed keep loading, as one-CNN members."""
    blob = _blob()
    single = [i for i, m in enumerate(blob["members"])
              if int(m["config"].get("cnn_members", 1)) == 1]
    assert 0 in single  # the 6-fix member has one CNN
    for i in single:
        blob["members"][i]["config"].pop("cnn_members", None)
    path = tmp_path / "old.pt"
    torch.save(blob, path)
    loaded = load_weights(path)
    shipped = load_weights(default_weights_path())
    for i in single:
        assert loaded.members[i].cfg == shipped.members[i].cfg
        assert loaded.members[i].cfg.cnn_members == 1 and len(loaded.members[i].cnns) == 1
