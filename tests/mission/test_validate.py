"""Mission files and `gcs-loc validate` (issue 2, item 6)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.errors import MissionError
from gcs_loc.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.yaml"))


def _quick() -> dict:
    return yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_shipped_missions_validate(path, capsys):
    assert main(["validate", str(path)]) == 0
    assert "ok" in capsys.readouterr().out


def test_paper_mission_is_the_papers_scenario():
    m = load_mission(ROOT / "missions" / "paper.yaml")
    assert m.ticks == 60 and m.planner.tick_s == 60.0 and len(m.vehicles) == 5
    assert [s.mode for s in m.scenario.segments] == ["cv", "ct", "ca"]
    assert [s.duration_s for s in m.scenario.segments] == [1200.0] * 3
    assert m.constraints.vmax_mps == pytest.approx(200 / 60, rel=1e-3)
    assert all(abs(v.start_x_m) <= 100 and abs(v.start_y_m) <= 100 for v in m.vehicles)


def _problems(doc) -> list[tuple[str, str]]:
    with pytest.raises(MissionError) as exc:
        parse_mission(doc if isinstance(doc, str) else yaml.safe_dump(doc), "x.yaml")
    return exc.value.problems


def test_wrong_type_is_reported_with_its_path():
    d = _quick()
    d["planner"]["particles"] = "many"
    assert ("planner.particles", "input should be a valid integer, unable to parse string as an integer") in _problems(d)


def test_negative_count_and_nan_and_unknown_key_all_listed():
    d = _quick()
    d["planner"]["particles"] = -3
    d["constraints"]["vmax_mps"] = float("nan")
    d["planner"]["partcles"] = 10
    d["vehicles"][1]["colour"] = "red"
    probs = dict(_problems(d))
    assert probs["planner.particles"] == "must be >= 2"
    assert probs["constraints.vmax_mps"] == "must be a finite number"
    assert probs["planner.partcles"] == "unknown key (did you mean 'particles'?)"
    assert probs["vehicles[1].colour"] == "unknown key"


def test_missing_section():
    d = _quick()
    del d["origin"]
    assert ("origin", "required key is missing") in _problems(d)


@pytest.mark.parametrize(
    "text,needle",
    [("a: [1, 2", "not valid YAML"), ("", "got empty"), ("- 1\n- 2\n", "got a list"),
     ("just words", "got a str"), ("a: &a [*a]", "")],
    ids=["unclosed", "empty", "list", "scalar", "recursive-alias"],
)
def test_not_a_mission_at_all(text, needle):
    probs = _problems(text)
    assert probs and needle in probs[0][1]


def test_yaml_bomb_is_refused_quickly():
    bomb = "a: &a [x,x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{c}: &{c} [{','.join('*' + p for _ in range(10))}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    )
    probs = _problems(bomb)
    assert "nodes" in probs[0][1]


def test_semantic_checks():
    d = _quick()
    d["vehicles"][1]["sysid"] = d["vehicles"][0]["sysid"]
    assert "sysids must be unique" in dict(_problems(d))[""]
    d = _quick()
    d["constraints"]["vmin_mps"] = 50.0
    d["scenario"]["segments"][1] = {"mode": "ct", "duration_s": 10}
    text = dict(_problems(d))
    assert "must not exceed vmax_mps" in text["constraints"]
    assert "turn_rate_dps" in text["scenario.segments[1]"]


def test_cli_lists_every_problem_and_exits_2(tmp_path, capsys):
    d = _quick()
    d["planner"]["particles"] = 0
    d["bogus"] = 1
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(d))
    good = ROOT / "missions" / "quick.yaml"
    assert main(["validate", str(good), str(bad)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert f"{bad}: planner.particles: must be >= 2" in err
    assert f"{bad}: bogus: unknown key" in err


def test_cli_unreadable_and_binary(tmp_path, capsys):
    binary = tmp_path / "b.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    assert main(["validate", str(tmp_path / "missing.yaml"), str(binary)]) == 2
    err = capsys.readouterr().err
    assert "cannot read file" in err and "not UTF-8" in err


def test_schema_is_json(capsys):
    assert main(["validate", "--schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "planner" in schema["properties"]
    # every key of every section has a description (an editor's hover help)
    models = {"Mission": schema, **schema["$defs"]}
    undescribed = [f"{name}.{key}" for name, m in models.items()
                   for key, prop in m.get("properties", {}).items()
                   if not prop.get("description")]
    assert undescribed == []
    assert sum(len(m.get("properties", {})) for m in models.values()) >= 68  # all of them


@pytest.mark.integration
def test_console_script_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    exe = Path(sys.executable).with_name("gcs-loc")
    out = subprocess.run([str(exe), "validate", str(bad)], capture_output=True, text=True)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    out = subprocess.run([str(exe), "sim"], capture_output=True, text=True)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    out = subprocess.run([str(exe), "validate", "--crlb", str(ROOT / "missions/paper.yaml")],
                         capture_output=True, text=True)
    assert out.returncode == 0 and "sqrt(trace CRLB)" in out.stdout
