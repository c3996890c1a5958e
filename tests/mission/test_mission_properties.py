"""Issue 17, item 6: property-based tests of mission reading through ``gcs-loc validate``.

Generated mutations of the shipped missions (weird values, deleted and mistyped keys, repeated
keys, bad connections, signing keys and weights, moved starts, obstacles and fences, numbers at
the edges of float) must give exit 0 or 2 within 5 s, never a traceback or exit 1, each problem
on its own ``FILE: key.path: message`` line; and a mission that validate accepts must get through
everything fly and sim build before they wait for the drones (so every mission fly or sim would
refuse is refused by validate first).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import io
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_loc.cli import main
from gcs_loc.mission import Mission, load_mission, signing_key_bytes

ROOT = Path(__file__).resolve().parents[2]
BASES = {p.stem: yaml.safe_load(p.read_text()) for p in sorted((ROOT / "missions").glob("*.yaml"))}
# CI-time budget: FAST_EXAMPLES run in well under 60 s on a shared 2-core machine; the slow
# lane runs SLOW_EXAMPLES (the goal is >= 2000 mutated missions)
FAST_EXAMPLES = 400
SLOW_EXAMPLES = 2000

CONNECTIONS = [
    "udpout:127.0.0.1:99999", "udpout:127.0.0.1:0", "udpout:127.0.0.1:14551", "udpout:localhost:14552",
    "udpin:127.0.0.1:47391", "udp:127.0.0.1:65535", "tcp:127.0.0.1:5760", "tcp::5760",
    "udpout:::1:14550", "udpout:300.1.1.1:14550", "udpout:127.0.0.1", "udpout:127.0.0.1:x",
    "tcpin:0.0.0.0:5760", "/dev/null", "/dev/null,57600", "/dev/ttyNOPE0", "/dev/ttyNOPE0,x",
    str(ROOT / "README.md"), "", " ", "garbage", "udpout:127.0.0.1:14553 ",
]
SIGNING_KEYS = ["ab" * 32, "zz" * 32, "abc", "/nonexistent/key", str(ROOT / "README.md"), ""]
WEIGHTS = ["/nonexistent/w.pt", str(ROOT / "README.md"), str(ROOT / "missions")]
EDGE_NUMBERS = [5e-324, -5e-324, 1e-300, 1e308, -1e308, 0, -0.0, 1, -1, 2**31, 2**63, 10**30,
                float("nan"), float("inf"), float("-inf"), 0.5, 255, 254, 65536]
weird_values = st.one_of(
    st.sampled_from(EDGE_NUMBERS), st.none(), st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.lists(st.integers(-5000, 5000), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(node: Any, prefix: tuple = ()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _parent(doc: Any, path: tuple) -> Any:
    node = doc
    for part in path[:-1]:
        node = node[part]
    return node


def _typo(key: str, i: int) -> str:
    i %= max(len(key), 1)
    return key[:i] + key[i + 1:] if len(key) > 3 else key + "x"


@st.composite
def mutated(draw) -> tuple[str, str]:
    """(mission text, the base it came from) after 1-4 mutations."""
    base = draw(st.sampled_from(sorted(BASES)))
    doc = copy.deepcopy(BASES[base])
    extra = ""
    for _ in range(draw(st.integers(1, 4))):
        paths = [p for p in _paths(doc) if p]
        op = draw(st.sampled_from(["set", "delete", "typo", "connection", "number", "start",
                                   "obstacle", "fence", "key", "weights", "duplicate"]))
        try:
            if op == "set":
                path = draw(st.sampled_from(paths))
                _parent(doc, path)[path[-1]] = draw(weird_values)
            elif op == "delete":
                path = draw(st.sampled_from(paths))
                del _parent(doc, path)[path[-1]]
            elif op == "typo":
                path = draw(st.sampled_from([p for p in paths if isinstance(p[-1], str)]))
                parent = _parent(doc, path)
                parent[_typo(path[-1], draw(st.integers(0, 20)))] = parent.pop(path[-1])
            elif op == "connection":
                i = draw(st.integers(0, len(doc["vehicles"]) - 1))
                doc["vehicles"][i]["connection"] = draw(st.sampled_from(CONNECTIONS))
            elif op == "number":
                num = [p for p in paths if isinstance(_parent(doc, p)[p[-1]], int | float)
                       and not isinstance(_parent(doc, p)[p[-1]], bool)]
                path = draw(st.sampled_from(num))
                _parent(doc, path)[path[-1]] = draw(st.sampled_from(EDGE_NUMBERS))
            elif op == "start":
                i = draw(st.integers(0, len(doc["vehicles"]) - 1))
                doc["vehicles"][i]["start_x_m"] = draw(st.integers(-6000, 6000))
                doc["vehicles"][i]["start_y_m"] = draw(st.integers(-6000, 6000))
            elif op == "obstacle":
                doc.setdefault("constraints", {}).setdefault("obstacles", []).append(
                    {"x_m": draw(st.integers(-200, 200)), "y_m": draw(st.integers(-200, 200)),
                     "radius_m": draw(st.sampled_from([1, 50, 150, 20000]))})
            elif op == "fence":
                fence = [[-3000, -3000], [4000, -3000], [4000, 4000], [-3000, 4000]]
                doc.setdefault("constraints", {})["geofence"] = draw(st.permutations(fence))
            elif op == "key":
                doc["signing_key"] = draw(st.sampled_from(SIGNING_KEYS))
            elif op == "weights":
                doc["predictor"] = {"method": "nn", "weights": draw(st.sampled_from(WEIGHTS))}
            elif op == "duplicate":
                extra += draw(st.sampled_from(["constraints: {}\n", "planner: {tick_s: 1}\n",
                                               "name: again\n"]))
        except (KeyError, IndexError, TypeError, AttributeError):
            continue  # an earlier mutation removed or replaced the parent
    try:
        text = yaml.safe_dump(doc, allow_unicode=True, sort_keys=False)
    except yaml.YAMLError:
        text = "name: [unrepresentable\n"
    return text + extra, base


@functools.lru_cache(maxsize=8)
def _predictor(cfg_json: str) -> Any:
    from gcs_loc.mission import Predictor
    from gcs_loc.prediction import build_predictor

    return build_predictor(Predictor.model_validate_json(cfg_json))


def what_fly_and_sim_build(mission: Mission) -> None:
    """Everything fly and sim build from a mission before waiting for the drones; raises what
    they would raise."""
    from gcs_loc.assembly import build_core, build_planner, build_solver
    from gcs_loc.link.ports import open_port
    from gcs_loc.service.runner import RunnerSettings
    from sitl_sim import RfConfig, Scenario, SwarmConfig, VehicleConfig

    key = signing_key_bytes(mission.signing_key)
    solver = build_solver(mission, stages=(_predictor(mission.predictor.model_dump_json()),
                                           build_planner(mission)))
    build_core(mission, solver, RunnerSettings())
    assert mission.ticks >= 1
    for conn in dict.fromkeys(v.connection for v in mission.vehicles):
        if conn.startswith("tcp:"):
            continue  # dialling would need someone listening: nothing about the mission
        port = open_port(conn)  # udpin binds, udpout resolves, a serial device opens
        try:
            port.write(b"\xfd")  # one byte to loopback or the device (where sendto overflowed)
        finally:
            port.close()
    em = mission.emitter
    SwarmConfig(
        origin_lat_deg=mission.origin.lat_deg, origin_lon_deg=mission.origin.lon_deg,
        origin_alt_m=mission.origin.alt_m,
        vehicles=[VehicleConfig(sysid=v.sysid, start_x_m=v.start_x_m, start_y_m=v.start_y_m)
                  for v in mission.vehicles],
        scenario=(Scenario.from_dict(mission.scenario.model_dump(exclude_defaults=True))
                  if mission.scenario is not None else None),
        rf=RfConfig(p0_dbm=em.p0_for_model_dbm, gamma=em.gamma, alpha=em.alpha,
                    sigma0_db=em.sigma0_db, rss_name=em.rss_name, rate_hz=mission.sim.rss_rate_hz),
        speedup=float(mission.sim.speedup), seed=int(mission.sim.seed), base_port=0,
        signing_key=key.hex() if key is not None else None)


def _validate(text: str) -> tuple[int, str, Path]:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mutant.yaml"
        path.write_text(text, encoding="utf-8")
        out, err = io.StringIO(), io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(["validate", str(path)])
        wall_s = time.perf_counter() - t0
        assert wall_s < 5.0, (wall_s, err.getvalue())  # the bound on every run
        if rc == 0:
            what_fly_and_sim_build(load_mission(path))
        return rc, err.getvalue(), path


def _check(case: tuple[str, str]) -> None:
    text, _base = case
    rc, err, path = _validate(text)
    assert rc in (0, 2), err
    assert "Traceback" not in err and "gcs-loc: error:" not in err, err
    if rc == 2:
        lines = err.splitlines()
        assert lines and all(ln.startswith(f"{path}: ") for ln in lines), err


@settings(max_examples=FAST_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated())
def test_mutated_missions_exit_0_or_2_and_validate_catches_what_fly_refuses(case):
    _check(case)


@pytest.mark.slow
@settings(max_examples=SLOW_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated())
def test_many_mutated_missions(case):
    _check(case)
