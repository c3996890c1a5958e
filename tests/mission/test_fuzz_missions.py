"""Mutated mission files never crash the loader: a Mission or a MissionError, nothing else."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_loc.errors import MissionError
from gcs_loc.mission import parse_mission

BASE = yaml.safe_load((Path(__file__).resolve().parents[2] / "missions" / "quick.yaml").read_text())

weird_values = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.just(float("nan")), st.just(1e308), st.just(-0.0), st.just("∞ ünïcödé ☢"),
    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


ALL_PATHS = [p for p in _paths(BASE) if p]


def _apply(doc, path, op, value):
    node = doc
    for part in path[:-1]:
        node = node[part]
    last = path[-1]
    if op == "delete" and isinstance(node, dict):
        del node[last]
    elif op == "unknown" and isinstance(node, dict):
        node[f"{last}_x"] = value
    else:
        node[last] = value


@pytest.mark.slow
@settings(max_examples=1200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    muts=st.lists(
        st.tuples(st.sampled_from(ALL_PATHS), st.sampled_from(["set", "delete", "unknown"]), weird_values),
        min_size=1, max_size=4,
    )
)
def test_mutated_missions_give_a_mission_or_precise_errors(muts):
    import copy

    doc = copy.deepcopy(BASE)
    for path, op, value in muts:
        try:
            _apply(doc, path, op, value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced the parent
    try:
        text = yaml.safe_dump(doc, allow_unicode=True)
    except yaml.YAMLError:
        return
    t0 = time.perf_counter()
    try:
        mission = parse_mission(text, "fuzz.yaml")
    except MissionError as exc:
        assert time.perf_counter() - t0 < 5.0
        assert exc.problems
        for key, msg in exc.problems:
            assert isinstance(key, str) and isinstance(msg, str) and msg
            assert "\n" not in msg
        assert str(exc).startswith("fuzz.yaml: ")
        return
    assert time.perf_counter() - t0 < 5.0
    # accepted: every number in it is finite
    for v in mission.model_dump().values():
        if isinstance(v, float):
            assert math.isfinite(v)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300) | st.text(max_size=300))
def test_random_bytes_and_text_never_crash(data):
    text = data.decode("utf-8", errors="replace") if isinstance(data, bytes) else data
    try:
        parse_mission(text, "r.yaml")
    except MissionError as exc:
        assert exc.problems
