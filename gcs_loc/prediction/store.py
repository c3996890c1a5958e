"""Weights files: what ``gcs-loc train`` writes and :class:`NnPredictor` reads.

A weights file is a ``torch.save`` dictionary (loaded with ``weights_only=True``, so it cannot run
code)::

    {"format": "gcs-loc-prediction-weights", "version": 1, "arch": ARCH,
     "config": NetConfig fields, "spread": {"nn": float, "single": float}, "state": {"cnn": ..., "rnn_cv": ..., "rnn_ca": ...,
     "rnn_ct": ..., "single": ...}, "meta": {...}}

Anything else — a missing or unreadable file, another format, version or architecture, or state
tensors that do not fit the stored config — is refused with :class:`gcs_loc.errors.WeightsError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from gcs_loc.errors import OutputError, WeightsError
from gcs_loc.prediction.networks import ARCH, HorizonRnn, ModeCnn, NetConfig

__all__ = ["FORMAT", "VERSION", "NetBundle", "save_weights", "load_weights", "check_writable"]

FORMAT = "gcs-loc-prediction-weights"
VERSION = 1
RNN_KEYS = ("rnn_cv", "rnn_ca", "rnn_ct")


class NetBundle:
    """The CNN, the three per-mode RNNs and the single (mode-blind) RNN, with their config."""

    def __init__(
        self,
        cfg: NetConfig,
        meta: dict[str, Any] | None = None,
        spread: dict[str, float] | None = None,
    ):
        self.cfg = cfg
        self.meta = dict(meta or {})
        #: factor on the predicted Cholesky factors, fitted on validation data for 90 % coverage
        self.spread = {"nn": 1.0, "single": 1.0, **(spread or {})}
        self.cnn = ModeCnn(cfg)
        self.rnns = [HorizonRnn(cfg) for _ in RNN_KEYS]
        self.single = HorizonRnn(cfg)

    def modules(self) -> dict[str, torch.nn.Module]:
        out: dict[str, torch.nn.Module] = {"cnn": self.cnn, "single": self.single}
        out.update(zip(RNN_KEYS, self.rnns, strict=True))
        return out

    def eval(self) -> NetBundle:
        for m in self.modules().values():
            m.eval()
        return self


def save_weights(bundle: NetBundle, path: Path) -> None:
    """Write ``bundle`` to ``path`` (parent folders created; written to a temporary file first).

    Raises
    ------
    gcs_loc.errors.OutputError
        The file or its folder cannot be written.
    """
    path = Path(path)
    check_writable(path)
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "arch": ARCH,
        "config": bundle.cfg.to_dict(),
        "spread": {k: float(v) for k, v in bundle.spread.items()},
        "state": {k: m.state_dict() for k, m in bundle.modules().items()},
        "meta": bundle.meta,
    }
    tmp = path.with_name(path.name + ".part")
    try:
        torch.save(blob, tmp)
        tmp.replace(path)
    except OSError as exc:
        raise OutputError(f"cannot write weights to {path}: {exc.strerror or exc}") from None


def check_writable(path: Path) -> None:
    """Create ``path``'s folder; :class:`gcs_loc.errors.OutputError` if it cannot be written."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {path.parent}: {exc.strerror or exc}") from None
    if path.is_dir():
        raise OutputError(f"{path} is a folder, not a weights file")
    if not os.access(path.parent, os.W_OK):
        raise OutputError(f"{path.parent} is not writable")


def load_weights(path: Path) -> NetBundle:
    """Read a weights file.

    Raises
    ------
    gcs_loc.errors.WeightsError
        Missing, unreadable, or of another format, version or architecture.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise WeightsError(f"{path}: not a readable weights file ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise WeightsError(f"{path}: not a gcs-loc prediction weights file")
    if blob.get("version") != VERSION:
        raise WeightsError(
            f"{path}: weights version {blob.get('version')!r}, this gcs-loc reads version {VERSION}"
        )
    if blob.get("arch") != ARCH:
        raise WeightsError(f"{path}: architecture {blob.get('arch')!r}, expected {ARCH!r}")
    try:
        cfg = NetConfig(**{k: int(v) for k, v in dict(blob["config"]).items()})
        spread = {k: float(blob["spread"][k]) for k in ("nn", "single")}
        if not all(0.0 < v < 100.0 for v in spread.values()):
            raise ValueError(f"spread factors out of range: {spread}")
        with torch.random.fork_rng():  # random init is overwritten below: keep the global RNG
            bundle = NetBundle(cfg, blob.get("meta") or {}, spread)
        state = blob["state"]
        for key, module in bundle.modules().items():
            module.load_state_dict(state[key])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise WeightsError(f"{path}: weights do not fit their config ({exc})") from None
    return bundle.eval()
