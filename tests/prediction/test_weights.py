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
from gcs_loc.prediction.store import FORMAT, VERSION, load_weights


def _blob():
    return torch.load(default_weights_path(), map_location="cpu", weights_only=True)


def test_shipped_weights_are_small_and_complete():
    path = default_weights_path()
    assert path.is_file() and path.stat().st_size < 2_000_000
    blob = _blob()
    assert (blob["format"], blob["version"], blob["arch"]) == (FORMAT, VERSION, ARCH)
    assert blob["meta"]["created_by"] == "gcs-loc train"
    assert blob["meta"]["n_train"] >= 100_000
    bundle = load_weights(path)
    assert bundle.cfg.window == 6
    assert 0.5 < bundle.spread["nn"] < 4.0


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
    blob = _blob()
    blob["config"]["hidden"] = blob["config"]["hidden"] * 2
    path = tmp_path / "w.pt"
    torch.save(blob, path)
    with pytest.raises(WeightsError, match="do not fit"):
        load_weights(path)
    blob = _blob()
    del blob["state"]["rnn_ct"]
    torch.save(blob, path)
    with pytest.raises(WeightsError):
        load_weights(path)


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


def test_shipped_long_window_weights_load_and_beat_the_short_window():
    path = default_weights_path().with_name("w12.pt")
    assert path.is_file() and path.stat().st_size < 2_000_000
    bundle = load_weights(path)
    assert bundle.cfg.window == 12 and bundle.meta["created_by"] == "gcs-loc train"
    long = build_predictor(Predictor(method="nn", window=12, weights=str(path)))
    short = build_predictor(Predictor(method="nn"))
    from gcs_loc.prediction.data import generate_windows

    d = generate_windows(900, np.random.default_rng(81), window=12, horizon=5)
    acc_long = np.mean(long.classify(d.fixes_m, d.dt_s) == d.mode_names())
    acc_short = np.mean(short.classify(d.fixes_m, d.dt_s) == d.mode_names())  # last 6 fixes
    assert acc_long >= 0.93 and acc_long > acc_short + 0.05, (acc_long, acc_short)
    with pytest.raises(WeightsError, match="window"):
        build_predictor(Predictor(method="nn", window=6, weights=str(path)))
