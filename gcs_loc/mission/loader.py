"""Load and validate mission files: YAML (safe loader only) → :class:`Mission`.

Every problem is reported with its key path (``planner.particles: must be > 0``), all of them in
one pass, through :class:`gcs_loc.errors.MissionError` (``docs/contracts.md`` §6.1). ``validate``,
``fly`` and ``sim`` all read missions through :func:`load_mission`, so they refuse the same
files: the schema (:mod:`gcs_loc.mission.models`), then the checks of
:mod:`gcs_loc.mission.checks` on every part that is valid on its own.
"""

from __future__ import annotations

import difflib
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from gcs_loc.errors import MissionError
from gcs_loc.mission.checks import (
    CheckScope,
    connection_problem,
    geometry_problems,
    identity_problems,
    signing_key_problem,
    weights_problem,
)
from gcs_loc.mission.models import (
    Constraints,
    Mission,
    Planner,
    Predictor,
    Scenario,
    Vehicle,
    ticks_problem,
)
from gcs_loc.mission.reading import (
    MAX_MISSION_BYTES,
    MAX_YAML_NODES,
    READ_TIMEOUT_S,
    key_text,
    load_yaml,
    read_bounded,
)

__all__ = [
    "load_mission",
    "parse_mission",
    "mission_schema",
    "CheckScope",
    "ConnectionOverrides",
    "MAX_MISSION_BYTES",
    "MAX_YAML_NODES",
]

Problem = tuple[str, str]


class ConnectionOverrides(typing.NamedTuple):
    """Connection strings given on the command line (``fly --base-port`` / ``--connection``).

    Attributes
    ----------
    base_port : int or None
        Vehicle i (0-based, in mission order) gets ``udpout:127.0.0.1:(base_port + 10·i)``,
        the ports of ``sitl-sim --base-port`` (§4.3).
    by_sysid : mapping of int to str
        ``SYSID -> CONNECTION``, applied after ``base_port``.
    """

    base_port: int | None = None
    by_sysid: Mapping[int, str] = types.MappingProxyType({})


def _key_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + key_text(part)
    return out


def _submodel(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside an annotation (``list[Obstacle]``, ``Scenario | None``, ...)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _submodel(arg)
        if found is not None:
            return found
    return None


def _fields_at(loc: tuple[Any, ...]) -> list[str]:
    """The key names allowed in the mapping at ``loc`` (empty if it is not a model)."""
    model: type[BaseModel] | None = Mission
    for part in loc:
        if model is None:
            return []
        if isinstance(part, int):
            continue
        field = model.model_fields.get(str(part))
        model = _submodel(field.annotation) if field is not None else None
    return list(model.model_fields) if model is not None else []


def _message(err: Mapping[str, Any]) -> str:
    msg = str(err.get("msg", "invalid"))
    typ = err.get("type", "")
    ctx = err.get("ctx") or {}
    if typ == "extra_forbidden":
        loc = tuple(err.get("loc", ()))
        near = difflib.get_close_matches(str(loc[-1]) if loc else "", _fields_at(loc[:-1]),
                                         n=1, cutoff=0.6)
        return f"unknown key (did you mean {near[0]!r}?)" if near else "unknown key"
    if typ == "missing":
        return "required key is missing"
    if typ == "greater_than":
        return f"must be > {ctx.get('gt')}"
    if typ == "greater_than_equal":
        return f"must be >= {ctx.get('ge')}"
    if typ == "less_than":
        return f"must be < {ctx.get('lt')}"
    if typ == "less_than_equal":
        return f"must be <= {ctx.get('le')}"
    if typ == "finite_number":
        return "must be a finite number"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    msg = " ".join(msg.split())  # one line, whatever the input held
    return msg[:1].lower() + msg[1:]


def _part(model: type[BaseModel], raw: Any) -> Any:
    """``raw`` validated as ``model`` on its own, or None (its errors are already reported)."""
    try:
        return model.model_validate(raw)
    except (ValidationError, RecursionError, OverflowError):
        return None


def _apply_overrides(data: dict[str, Any], overrides: ConnectionOverrides) -> list[Problem]:
    vehicles = data.get("vehicles")
    if not isinstance(vehicles, list):
        return [("vehicles", "required to apply --base-port / --connection")]
    out: list[Problem] = []
    rows = [v if isinstance(v, dict) else None for v in vehicles]
    if overrides.base_port is not None:
        for i, row in enumerate(rows):
            if row is not None:
                row["connection"] = f"udpout:127.0.0.1:{overrides.base_port + 10 * i}"
    for sysid, conn in overrides.by_sysid.items():
        hits = [row for row in rows if row is not None and row.get("sysid") == sysid]
        if not hits:
            out.append(("", f"--connection {sysid}={conn}: no vehicle has sysid {sysid}"))
        for row in hits:
            row["connection"] = conn
    return out


def _checks(data: dict[str, Any], mission: Mission | None, scope: CheckScope) -> list[Problem]:
    """The problems beyond the schema, on every part that is valid on its own."""
    raw_vehicles = data.get("vehicles") if isinstance(data.get("vehicles"), list) else []
    if mission is not None:
        vehicles = list(enumerate(mission.vehicles))
        constraints, scenario = mission.constraints, mission.scenario
        predictor, planner = mission.predictor, mission.planner
        out: list[Problem] = []
    else:
        vehicles = [(i, v) for i, raw in enumerate(raw_vehicles)
                    if (v := _part(Vehicle, raw)) is not None]
        raw_c = data.get("constraints", {})
        # the geometry needs only the fence and the obstacles: check them even when another
        # constraint is wrong
        constraints = _part(Constraints, {k: raw_c[k] for k in ("geofence", "obstacles")
                                          if k in raw_c} if isinstance(raw_c, dict) else raw_c)
        raw_scenario = data.get("scenario")
        scenario = _part(Scenario, raw_scenario) if raw_scenario is not None else None
        predictor = _part(Predictor, data.get("predictor", {}))
        planner = _part(Planner, data.get("planner", {}))
        # the schema's mission-wide checks did not run: run them on the valid parts
        out = identity_problems([v for _, v in vehicles])
        duration = data.get("duration_s")
        if planner is not None and isinstance(duration, int | float) and duration > 0:
            msg = ticks_problem(float(duration), planner.tick_s)
            out += [("", msg)] if msg is not None else []
    out += geometry_problems(vehicles, constraints, scenario)
    if scope.links:
        for i, raw in enumerate(raw_vehicles):
            conn = raw.get("connection") if isinstance(raw, dict) else None
            if isinstance(conn, str) and 0 < len(conn.strip()) <= 256:
                msg = connection_problem(conn.strip())
                out += [(f"vehicles[{i}].connection", msg)] if msg is not None else []
    if scope.files:
        key = data.get("signing_key")
        if isinstance(key, str) and 0 < len(key.strip()) <= 4096:
            msg = signing_key_problem(key)
            out += [("signing_key", msg)] if msg is not None else []
        if predictor is not None:
            msg = weights_problem(predictor)
            out += [("predictor.weights", msg)] if msg is not None else []
    return out


def parse_mission(text: str, path: str = "<string>", scope: CheckScope = CheckScope(),
                  overrides: ConnectionOverrides | None = None) -> Mission:
    """Parse mission YAML text and run every check of ``scope``.

    Parameters
    ----------
    text : str
    path : str
        Names the file in the problems.
    scope : CheckScope
        The machine-dependent checks to run (all by default; ``sim`` leaves out ``links``).
    overrides : ConnectionOverrides, optional
        Connection strings from the command line, checked like the file's.

    Raises
    ------
    MissionError
        Not YAML, not a mapping, too large, or failing validation (every problem listed).
    """
    if len(text) > MAX_MISSION_BYTES or len(text.encode("utf-8", errors="replace")) > MAX_MISSION_BYTES:
        raise MissionError(path, [("", f"file is larger than {MAX_MISSION_BYTES} bytes")])
    doc = load_yaml(text, path)
    data = doc.data
    if not isinstance(data, dict):
        kind = "empty" if data is None else f"a {type(data).__name__}"
        raise MissionError(path, [("", f"a mission must be a mapping of sections, got {kind}")])
    bad_keys = [k for k in data if not isinstance(k, str)]
    if bad_keys:
        raise MissionError(path, [("", f"top-level keys must be strings, got {bad_keys[0]!r}")])
    problems: list[Problem] = list(doc.duplicates)
    if overrides is not None:
        problems += _apply_overrides(data, overrides)
    mission: Mission | None = None
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        problems += [(_key_path(e["loc"]), _message(e)) for e in exc.errors()]
    except (RecursionError, OverflowError) as exc:
        raise MissionError(path, [("", f"cannot be validated: {type(exc).__name__}")]) from None
    problems += _checks(data, mission, scope)
    problems = list(dict.fromkeys(problems))  # the schema and the checks may say the same thing
    if problems:
        raise MissionError(path, problems)
    assert mission is not None
    return mission


def load_mission(path: str | Path, scope: CheckScope = CheckScope(),
                 overrides: ConnectionOverrides | None = None,
                 timeout_s: float = READ_TIMEOUT_S) -> Mission:
    """Read (at most ``MAX_MISSION_BYTES``, within ``timeout_s``) and validate a mission file.

    Raises
    ------
    MissionError
        Unreadable, too large or too slow to read, not UTF-8, not YAML, or invalid.
    """
    p = Path(path)
    raw = read_bounded(p, MAX_MISSION_BYTES, timeout_s)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(str(p), [("", f"not UTF-8 text (byte {exc.start})")]) from None
    return parse_mission(text, str(p), scope, overrides)


def mission_schema() -> str:
    """JSON Schema of the mission file, for editors (every key with its description)."""
    from gcs_loc.mission.descriptions import describe_schema

    return json.dumps(describe_schema(Mission.model_json_schema()), indent=2)
