"""Issue 17, items 1-2: validate runs every check fly/sim would, all in one pass, and reads any
file within bounds. The hand cases of the issue are the regression corpus here."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.errors import MissionError
from gcs_loc.mission import CheckScope, ConnectionOverrides, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
QUICK_TEXT = (ROOT / "missions" / "quick.yaml").read_text()


def _quick() -> dict:
    return yaml.safe_load(QUICK_TEXT)


def _write(tmp_path: Path, doc: dict | str, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return path


def _problems(path: Path, **kw) -> dict[str, str]:
    with pytest.raises(MissionError) as exc:
        load_mission(path, **kw)
    return dict(exc.value.problems)


def _set(doc: dict, dotted: str, value) -> dict:
    node = doc
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node[p]
    node[int(parts[-1]) if parts[-1].isdigit() else parts[-1]] = value
    return doc


# (case id, mutation of quick.yaml, key path, words of the message)
HAND_CASES = [
    ("port-out-of-range", lambda d: _set(d, "vehicles.0.connection", "udpout:127.0.0.1:99999"),
     "vehicles[0].connection", "not in 1..65535"),
    ("port-zero", lambda d: _set(d, "vehicles.1.connection", "tcp:127.0.0.1:0"),
     "vehicles[1].connection", "not in 1..65535"),
    ("no-port", lambda d: _set(d, "vehicles.1.connection", "udpout:127.0.0.1"),
     "vehicles[1].connection", "must be of the form"),
    ("bad-host", lambda d: _set(d, "vehicles.2.connection", "udpout:no host!:14550"),
     "vehicles[2].connection", "neither an IPv4 address nor a host name"),
    ("ipv6-host", lambda d: _set(d, "vehicles.2.connection", "udpout:::1:14550"),
     "vehicles[2].connection", "neither an IPv4 address"),
    ("bad-ipv4", lambda d: _set(d, "vehicles.2.connection", "udpin:300.1.2.3:14550"),
     "vehicles[2].connection", "neither an IPv4 address"),
    ("missing-serial", lambda d: _set(d, "vehicles.0.connection", "/dev/ttyNOPE0,57600"),
     "vehicles[0].connection", "nor an existing serial device"),
    ("not-a-serial-device", lambda d: _set(d, "vehicles.0.connection", str(ROOT / "README.md")),
     "vehicles[0].connection", "not a serial device"),
    ("bad-baud", lambda d: _set(d, "vehicles.0.connection", "/dev/null,12345"),
     "vehicles[0].connection", "baud rate"),
    ("not-a-tty", lambda d: _set(d, "vehicles.0.connection", "/dev/null"),
     "vehicles[0].connection", "not a serial device (a mem device)"),
    ("unsupported-kind", lambda d: _set(d, "vehicles.0.connection", "tcpin:0.0.0.0:5760"),
     "vehicles[0].connection", "not supported"),
    ("bad-signing-key", lambda d: {**d, "signing_key": "zz" * 32},
     "signing_key", "must be 64 hex digits"),
    ("missing-signing-key-file", lambda d: {**d, "signing_key": "/nonexistent/key.bin"},
     "signing_key", "must be 64 hex digits"),
    ("missing-weights", lambda d: {**d, "predictor": {"method": "nn", "weights": "/no/w.pt"}},
     "predictor.weights", "weights file not found"),
    ("start-outside-fence", lambda d: _set(d, "vehicles.3.start_x_m", -5000),
     "vehicles[3]", "outside constraints.geofence"),
    ("start-inside-obstacle", lambda d: _set(d, "constraints.obstacles",
                                            [{"x_m": 60, "y_m": 0, "radius_m": 10}]),
     "vehicles[1]", "inside constraints.obstacles[0]"),
    ("self-intersecting-fence", lambda d: _set(d, "constraints.geofence",
                                              [[-3000, -3000], [4000, 4000], [4000, -3000],
                                               [-3000, 4000]]),
     "constraints.geofence", "not a simple polygon"),
    ("flat-fence", lambda d: _set(d, "constraints.geofence", [[0, 0], [1, 1], [2, 2]]),
     "constraints.geofence", "encloses no area"),
    ("emitter-outside-fence", lambda d: _set(d, "scenario.emitter_start.x_m", 9000),
     "scenario.emitter_start", "outside constraints.geofence"),
    ("obstacles-cover-fence", lambda d: _set(d, "constraints.obstacles",
                                            [{"x_m": 500, "y_m": 500, "radius_m": 6000}]),
     "constraints.obstacles", "cover the whole geofence"),
    ("tiny-tick", lambda d: _set(d, "planner.tick_s", 5e-324),
     "", "ticks: at most 1000000"),
    ("huge-speed", lambda d: _set(d, "constraints.vmax_mps", 1e308),
     "constraints.vmax_mps", "must be <= 1000"),
    ("huge-separation", lambda d: _set(d, "constraints.min_separation_m", 1e300),
     "constraints.min_separation_m", "must be <="),
]


@pytest.mark.parametrize("mutate,key,words", [c[1:] for c in HAND_CASES],
                         ids=[c[0] for c in HAND_CASES])
def test_each_hand_case_is_refused_with_its_key_path_by_validate_and_fly(
        tmp_path, capsys, mutate, key, words):
    path = _write(tmp_path, mutate(_quick()))
    probs = _problems(path)
    assert key in probs, probs
    assert words in probs[key]
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {key + ': ' if key else ''}{probs[key]}" in err.splitlines()
    # fly reads the mission through the same checks: refused before any link or output
    out = tmp_path / "out"
    assert main(["fly", str(path), "--out", str(out)]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert not out.exists()


def test_every_problem_in_one_pass(tmp_path):
    d = _quick()
    d["constraints"]["vmax_mps"] = -1  # a schema error used to hide the others
    d["vehicles"][1]["sysid"] = 1
    d["vehicles"][0]["connection"] = "udpout:127.0.0.1:99999"
    d["vehicles"][4]["start_x_m"] = 1e5
    d["signing_key"] = "abc"
    d["planner"]["partcles"] = 10
    probs = _problems(_write(tmp_path, d))
    assert probs["constraints.vmax_mps"] == "must be > 0.0"
    assert "sysids must be unique" in probs[""]
    assert "99999" in probs["vehicles[0].connection"]
    assert "outside constraints.geofence" in probs["vehicles[4]"]
    assert "signing_key" in probs
    assert probs["planner.partcles"] == "unknown key (did you mean 'particles'?)"


def test_a_mistyped_section_gets_a_suggestion_too(tmp_path):
    d = _quick()
    d["constraint"] = d.pop("constraints")
    d["vehicles"][0]["altitute_m"] = d["vehicles"][0].pop("altitude_m")
    probs = _problems(_write(tmp_path, d))
    assert probs["constraint"] == "unknown key (did you mean 'constraints'?)"
    assert probs["vehicles[0].altitute_m"] == "unknown key (did you mean 'altitude_m'?)"


def test_duplicate_keys_name_both_lines(tmp_path):
    # the case: `constraints: {}` appended silently dropped the geofence and obstacles
    text = QUICK_TEXT + "constraints: {}\n"
    first = QUICK_TEXT.splitlines().index("constraints:") + 1
    last = len(text.splitlines())
    probs = _problems(_write(tmp_path, text))
    assert probs["constraints"].startswith(f"duplicate key (lines {first} and {last})")
    nested = QUICK_TEXT.replace("  tick_s: 30\n", "  tick_s: 30\n  tick_s: 60\n")
    assert "duplicate key" in _problems(_write(tmp_path, nested))["planner.tick_s"]


def test_sim_does_not_check_the_connections_it_replaces(tmp_path):
    d = _set(_quick(), "vehicles.0.connection", "/dev/ttyNOPE0")
    path = _write(tmp_path, d)
    assert "vehicles[0].connection" in _problems(path)
    assert load_mission(path, CheckScope(links=False)).vehicles[0].connection == "/dev/ttyNOPE0"


def test_overrides_replace_and_are_checked(tmp_path):
    path = ROOT / "missions" / "quick.yaml"
    m = load_mission(path, overrides=ConnectionOverrides(15000, {3: "tcp:10.0.0.3:5760"}))
    assert [v.connection for v in m.vehicles] == [
        "udpout:127.0.0.1:15000", "udpout:127.0.0.1:15010", "tcp:10.0.0.3:5760",
        "udpout:127.0.0.1:15030", "udpout:127.0.0.1:15040"]
    probs = _problems(path, overrides=ConnectionOverrides(65530, {9: "udp:0.0.0.0:1"}))
    assert "no vehicle has sysid 9" in probs[""]
    assert "not in 1..65535" in probs["vehicles[1].connection"]  # 65540


def test_shipped_missions_pass_every_check():
    for path in sorted((ROOT / "missions").glob("*.yaml")):
        load_mission(path)


# --- bounded reading ----------------------------------------------------------------------


def test_dev_zero_is_refused_at_the_cap():
    t0 = time.perf_counter()
    assert "larger than 1048576 bytes" in _problems(Path("/dev/zero"))[""]
    assert time.perf_counter() - t0 < 1.0


def test_a_huge_sparse_file_is_refused_without_reading_it(tmp_path):
    path = tmp_path / "huge.yaml"
    with open(path, "wb") as fh:
        fh.truncate(50 << 30)  # 50 GB that stat() reports; reading it would take minutes
    t0 = time.perf_counter()
    assert "larger than" in _problems(path)[""]
    assert time.perf_counter() - t0 < 1.0


def test_a_fifo_nobody_writes_times_out(tmp_path):
    fifo = tmp_path / "m.fifo"
    os.mkfifo(fifo)
    t0 = time.perf_counter()
    assert "nothing to read for 0.3 s" in _problems(fifo, timeout_s=0.3)[""]
    assert time.perf_counter() - t0 < 2.0


def test_a_fifo_with_a_writer_is_read(tmp_path):
    fifo = tmp_path / "m.fifo"
    os.mkfifo(fifo)

    def write() -> None:
        with open(fifo, "w") as fh:  # blocks until the reader opens it
            fh.write(QUICK_TEXT)

    t = threading.Thread(target=write)
    t.start()
    try:
        assert load_mission(fifo, timeout_s=5.0).name == "quick"
    finally:
        t.join(5.0)


def test_a_directory_is_one_sentence(tmp_path):
    assert _problems(tmp_path)[""] == "cannot read file: it is a directory"


@pytest.mark.parametrize("text,words", [
    ("a: " + "[" * 100 + "]" * 100, "nested deeper than 64"),
    ("a: &a [*a]", "undefined or recursive"),
    ("a: !!python/object/apply:os.system [ls]", "is not allowed"),
    ("a: !!python/name:os.system x", "could not determine a constructor"),
    ("--- {name: a}\n--- {name: b}\n", "more than one YAML document"),
    ("? [1, 2]\n: x\n", "a mapping key must be a scalar"),
], ids=["deep", "recursive", "python-tag", "python-scalar-tag", "two-documents", "list-key"])
def test_yaml_guards(text, words):
    with pytest.raises(MissionError) as exc:
        parse_mission(text, "x.yaml")
    assert words in exc.value.problems[0][1]


def test_anchors_aliases_and_merges_still_work():
    text = QUICK_TEXT.replace(
        "vehicles:\n  - {id: uav1, sysid: 1,",
        "defaults: &v {altitude_m: 100}\nvehicles:\n  - {<<: *v, id: uav1, sysid: 1,")
    with pytest.raises(MissionError) as exc:  # `defaults` is not a section: only that
        parse_mission(text, "x.yaml")
    assert dict(exc.value.problems) == {"defaults": "unknown key"}


@pytest.mark.parametrize("shape", ["comment", "fence", "obstacles", "distinct", "segments",
                                   "strings"])
def test_a_1mb_mission_is_refused_or_parsed_within_a_second(tmp_path, shape):
    pad = 1_000_000 - len(QUICK_TEXT)
    body = {
        "comment": "#" + "x" * pad,
        "fence": "bulk: [" + ",".join(["[1.5,2.5]"] * (pad // 10)) + "]",
        "obstacles": "bulk: [" + ",".join(["{x_m: 1, y_m: 2, radius_m: 3}"] * (pad // 30)) + "]",
        "distinct": "bulk: [" + ",".join(f"{{x_m: {i}, y_m: {i + 0.5}, radius_m: {3 * i}}}"
                                         for i in range(pad // 40)) + "]",
        "segments": "bulk: [" + ",".join(["{mode: cv, duration_s: 1}"] * (pad // 26)) + "]",
        "strings": "bulk: '" + "y" * (pad - 10) + "'",
    }[shape]
    path = _write(tmp_path, QUICK_TEXT + body[:pad] + "\n")
    assert path.stat().st_size <= 1 << 20
    t0 = time.perf_counter()
    try:
        load_mission(path)
        outcome = "parsed"
    except MissionError as exc:
        outcome = "refused"
        assert len(exc.problems) < 10  # a few sentences, not one per element
    assert time.perf_counter() - t0 < 1.0
    assert outcome == ("parsed" if shape == "comment" else "refused")


def test_a_pseudo_terminal_is_a_serial_device(tmp_path):
    master, slave = os.openpty()
    try:
        d = _set(_quick(), "vehicles.0.connection", f"{os.ttyname(slave)},115200")
        assert load_mission(_write(tmp_path, d)).vehicles[0].connection.endswith(",115200")
    finally:
        os.close(master)
        os.close(slave)


def test_a_key_with_control_characters_stays_on_one_line(tmp_path, capsys):
    # found by test_mission_properties: a key "\r" split validate's line in two
    text = QUICK_TEXT.replace("origin: {", 'origin: {"\\r": 0, "a b": 1, ')
    path = _write(tmp_path, text)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"{path}: origin.'\\r': unknown key", f"{path}: origin.'a b': unknown key"]


def test_the_largest_valid_mission_is_read_and_checked_within_a_second(tmp_path):
    import math

    d = _quick()
    d["vehicles"] = [{"id": f"u{i}", "sysid": i + 1, "connection": f"udpout:127.0.0.1:{20000 + i}",
                      "start_x_m": 40.0 * (i % 25), "start_y_m": 40.0 * (i // 25)}
                     for i in range(250)]
    d["constraints"]["obstacles"] = [{"x_m": -2000.0 + 3.0 * i, "y_m": -2500.0, "radius_m": 1.0}
                                     for i in range(1000)]
    d["constraints"]["geofence"] = [[8000 * math.cos(2 * math.pi * k / 1000),
                                     8000 * math.sin(2 * math.pi * k / 1000)] for k in range(1000)]
    d["scenario"]["segments"] = [{"mode": "cv", "duration_s": 1.0}] * 1000
    path = _write(tmp_path, d)
    t0 = time.perf_counter()
    m = load_mission(path)
    assert time.perf_counter() - t0 < 1.0
    assert len(m.vehicles) == 250 and len(m.constraints.obstacles) == 1000


def test_self_intersection_agrees_with_a_pair_by_pair_check():
    import numpy as np

    from gcs_loc.mission.checks import _self_intersection

    def brute(p):
        def turn(a, b, c):
            return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

        def box(a, b, c):
            return (min(a[0], b[0]) <= c[0] <= max(a[0], b[0])
                    and min(a[1], b[1]) <= c[1] <= max(a[1], b[1]))

        v = len(p)
        for i in range(v):
            for j in range(i + 2, v):
                if i == 0 and j == v - 1:
                    continue
                p1, q1, p2, q2 = p[i], p[(i + 1) % v], p[j], p[(j + 1) % v]
                o = turn(p1, q1, p2), turn(p1, q1, q2), turn(p2, q2, p1), turn(p2, q2, q1)
                if ((o[0] * o[1] < 0 and o[2] * o[3] < 0) or (o[0] == 0 and box(p1, q1, p2))
                        or (o[1] == 0 and box(p1, q1, q2)) or (o[2] == 0 and box(p2, q2, p1))
                        or (o[3] == 0 and box(p2, q2, q1))):
                    return i, j
        return None

    rng = np.random.default_rng(17)
    polys = [rng.integers(0, 5, size=(int(rng.integers(4, 9)), 2)).astype(float)
             for _ in range(300)]
    found = [_self_intersection(p) for p in polys]
    assert found == [brute(p) for p in polys]
    assert sum(f is None for f in found) > 5 and sum(f is not None for f in found) > 5
