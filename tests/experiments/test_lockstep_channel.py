"""The lockstep world draws RSS through the scenario's simulated channel, as ``gcs-loc sim``
does, and leaves the stream untouched without one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs_loc.assembly import rss_model_of
from gcs_loc.experiments.lockstep import LockstepWorld
from gcs_loc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]


def test_without_a_channel_the_rss_stream_is_the_plain_model() -> None:
    mission = load_mission(ROOT / "missions" / "paper.yaml")
    world = LockstepWorld(mission, np.random.default_rng(5))
    assert world.channel is None
    rng = np.random.default_rng(5)
    model = rss_model_of(mission)
    for _ in range(3):
        rss, pos = world.rss()
        expected = model.simulate(pos, world.truth(world.t_s), rng)
        np.testing.assert_array_equal(rss, expected)
        world.step()


def test_the_realistic_channel_reaches_the_lockstep_samples() -> None:
    mission = load_mission(ROOT / "missions" / "paper-realistic.yaml")
    world = LockstepWorld(mission, np.random.default_rng(5))
    assert world.channel is not None
    got = []
    for _ in range(50):
        rss, _pos = world.rss()
        got.append(rss)
        for _ in range(10):
            world.step()
    got = np.concatenate(got)
    finite = got[np.isfinite(got)]
    assert finite.size > 0.9 * got.size
    # the preset's 1 dB receiver steps (the plain model's draws are never whole numbers)
    np.testing.assert_allclose(finite, np.round(finite), atol=1e-9)
