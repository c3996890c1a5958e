"""Weights files: what ``gcs-loc train`` writes and :class:`NnPredictor` reads.

A weights file holds one or more *members*, each the complete set of networks for one window
length (the mode CNN, the three per-mode GRUs and the single GRU); the predictor uses the longest
member whose window fits the fixes it is given (``docs/prediction.md``). The shipped default has
a 6-fix and a 12-fix member. The file is a ``torch.save`` dictionary (loaded with
``weights_only=True``, so it cannot run code)::

    {"format": "gcs-loc-prediction-weights", "version": 2, "arch": ARCH,
     "members": [{"config": NetConfig fields, "spread": {"nn": float, "single": float},
                  "state": {"cnn": ..., "rnn_cv": ..., "rnn_ca": ..., "rnn_ct": ...,
                            "single": ...},
                  "meta": {...}}, ...],
     "meta": {...}}

A member whose config has ``cnn_members`` > 1 holds a CNN ensemble
(:class:`~gcs_loc.prediction.networks.ModeCnnEnsemble`) under ``"cnn"`` (keys ``nets.<i>.*``);
configs without that key (all files written before it existed) hold one CNN. A member whose
config has ``cnn_cov`` = 1 also holds, under ``"cov_cnn"``, the mode CNN that reads the fixes'
covariances (both shipped members do); configs without that key hold none.

Anything else — a missing or unreadable file, another format, version (version 1 files held a
single window's networks at the top level) or architecture, no members, two members of the same
window, or state tensors that do not fit the stored config — is refused with
:class:`gcs_loc.errors.WeightsError`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from gcs_loc.errors import OutputError, WeightsError
from gcs_loc.prediction.networks import ARCH, HorizonRnn, ModeCnn, ModeCnnEnsemble, NetConfig

__all__ = [
    "FORMAT",
    "VERSION",
    "NetBundle",
    "WindowBundles",
    "save_weights",
    "load_weights",
    "member_entry",
    "member_from_entry",
    "check_writable",
]

FORMAT = "gcs-loc-prediction-weights"
VERSION = 2
RNN_KEYS = ("rnn_cv", "rnn_ca", "rnn_ct")


class NetBundle:
    """The networks for one window length: the CNN, three per-mode RNNs and the single RNN.

    With ``cfg.cnn_members`` > 1 ``cnn`` is a :class:`ModeCnnEnsemble`; its first CNN and the
    RNNs are initialised before the other CNNs, so under one torch seed they start from the same
    weights as in a one-CNN bundle. With ``cfg.cnn_cov`` = 1 ``cov_cnn`` is the mode CNN that
    also reads the fixes' covariances, initialised last (the others start as without it);
    otherwise None.
    """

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
        self.cnn: ModeCnn | ModeCnnEnsemble = ModeCnn(cfg)
        self.rnns = [HorizonRnn(cfg) for _ in RNN_KEYS]
        self.single = HorizonRnn(cfg)
        if cfg.cnn_members > 1:
            more = [ModeCnn(cfg) for _ in range(cfg.cnn_members - 1)]
            self.cnn = ModeCnnEnsemble([self.cnn, *more])
        self.cov_cnn: ModeCnn | None = ModeCnn(cfg, with_cov=True) if cfg.cnn_cov else None

    @property
    def cnns(self) -> list[ModeCnn]:
        """The mode CNNs (one, or the members of the ensemble)."""
        return list(self.cnn.nets) if isinstance(self.cnn, ModeCnnEnsemble) else [self.cnn]

    def modules(self) -> dict[str, torch.nn.Module]:
        out: dict[str, torch.nn.Module] = {"cnn": self.cnn, "single": self.single}
        out.update(zip(RNN_KEYS, self.rnns, strict=True))
        if self.cov_cnn is not None:
            out["cov_cnn"] = self.cov_cnn
        return out

    def eval(self) -> NetBundle:
        for m in self.modules().values():
            m.eval()
        return self


class WindowBundles:
    """The members of a weights file: one :class:`NetBundle` per window length.

    Parameters
    ----------
    members : iterable of NetBundle
        At least one; window lengths distinct (they are kept sorted, shortest first).
    meta : dict, optional
        File-level metadata (seed, training seconds, ...).

    Raises
    ------
    ValueError
        No members, or two of the same window; members of different horizons.
    """

    def __init__(self, members: Iterable[NetBundle], meta: dict[str, Any] | None = None):
        self.members = sorted(members, key=lambda m: m.cfg.window)
        if not self.members:
            raise ValueError("a weights file needs at least one member")
        windows = [m.cfg.window for m in self.members]
        if len(set(windows)) != len(windows):
            raise ValueError(f"two members of the same window: {windows}")
        if len({m.cfg.horizon for m in self.members}) != 1:
            raise ValueError("all members must predict the same horizon")
        self.meta = dict(meta or {})

    @classmethod
    def of(cls, bundle: NetBundle | WindowBundles) -> WindowBundles:
        """``bundle`` itself, or a single :class:`NetBundle` as a one-member set."""
        return bundle if isinstance(bundle, WindowBundles) else cls([bundle], bundle.meta)

    @property
    def windows(self) -> tuple[int, ...]:
        """Window lengths of the members, shortest first."""
        return tuple(m.cfg.window for m in self.members)

    @property
    def min_window(self) -> int:
        """The fewest fixes any member can use."""
        return self.members[0].cfg.window

    def for_fixes(self, n_fixes: int) -> NetBundle | None:
        """The longest member whose window is at most ``n_fixes`` (None if there is none)."""
        fit = [m for m in self.members if m.cfg.window <= int(n_fixes)]
        return fit[-1] if fit else None

    def eval(self) -> WindowBundles:
        for m in self.members:
            m.eval()
        return self


def save_weights(bundle: NetBundle | WindowBundles, path: Path) -> None:
    """Write ``bundle`` (all its members) to ``path`` (folders created; via a temporary file).

    Raises
    ------
    gcs_loc.errors.OutputError
        The file or its folder cannot be written.
    """
    path = Path(path)
    check_writable(path)
    bundles = WindowBundles.of(bundle)
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "arch": ARCH,
        "members": [member_entry(m) for m in bundles.members],
        "meta": bundles.meta,
    }
    tmp = path.with_name(path.name + ".part")
    try:
        torch.save(blob, tmp)
        tmp.replace(path)
    except OSError as exc:
        raise OutputError(f"cannot write weights to {path}: {exc.strerror or exc}") from None


def member_entry(member: NetBundle) -> dict[str, Any]:
    """One member as stored in a weights file (also how training workers hand one back)."""
    return {
        "config": member.cfg.to_dict(),
        "spread": {k: float(v) for k, v in member.spread.items()},
        "state": {k: mod.state_dict() for k, mod in member.modules().items()},
        "meta": member.meta,
    }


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


def member_from_entry(entry: Any) -> NetBundle:
    """The :class:`NetBundle` of a :func:`member_entry` dictionary.

    Raises
    ------
    KeyError, TypeError, ValueError, RuntimeError
        The entry does not describe a member (:func:`load_weights` turns these into
        :class:`gcs_loc.errors.WeightsError`).
    """
    cfg = NetConfig(**{k: int(v) for k, v in dict(entry["config"]).items()})
    spread = {k: float(entry["spread"][k]) for k in ("nn", "single")}
    if not all(0.0 < v < 100.0 for v in spread.values()):
        raise ValueError(f"spread factors out of range: {spread}")
    with torch.random.fork_rng():  # random init is overwritten below: keep the global RNG
        member = NetBundle(cfg, entry.get("meta") or {}, spread)
    state = entry["state"]
    extra = set(state) - set(member.modules())
    if extra:
        raise ValueError(f"networks {sorted(extra)} that the config does not have")
    for key, module in member.modules().items():
        module.load_state_dict(state[key])
    return member


def load_weights(path: Path) -> WindowBundles:
    """Read a weights file.

    Returns
    -------
    WindowBundles
        Its members, shortest window first.

    Raises
    ------
    gcs_loc.errors.WeightsError
        Missing, unreadable, of another format, version or architecture, or state that does not
        fit its config.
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
            f"{path}: weights version {blob.get('version')!r}, this gcs-loc reads version "
            f"{VERSION} (retrain with `gcs-loc train`)"
        )
    if blob.get("arch") != ARCH:
        raise WeightsError(f"{path}: architecture {blob.get('arch')!r}, expected {ARCH!r}")
    try:
        members = [member_from_entry(e) for e in list(blob["members"])]
        bundles = WindowBundles(members, blob.get("meta") or {})
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise WeightsError(f"{path}: weights do not fit their config ({exc})") from None
    return bundles.eval()
