"""Shared assertions of the prediction tests."""

from __future__ import annotations

from collections.abc import Iterable

import torch


def assert_same_networks(pairs: Iterable[tuple[torch.nn.Module, torch.nn.Module]]) -> None:
    """Every pair of modules has the same parameter names and exactly equal tensors."""
    for a, b in pairs:
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for name, t in sa.items():
            assert torch.equal(t, sb[name]), name


def train_tiny12_pair(seed: int, **net_changes):
    """The ``tiny`` size's 12-fix member trained twice from ``seed`` (stream 12), single-
    threaded: as it is, and with ``net_changes`` applied to its :class:`NetConfig`."""
    from dataclasses import replace

    from gcs_loc.prediction.nn import single_thread
    from gcs_loc.prediction.training import SIZES, train_bundle

    tiny12 = SIZES["tiny"][1]
    changed = replace(tiny12, net=replace(tiny12.net, **net_changes))
    with single_thread():
        return train_bundle(tiny12, seed, stream=12), train_bundle(changed, seed, stream=12)
