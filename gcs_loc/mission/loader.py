"""Load and validate mission files: YAML (safe loader only) → :class:`Mission`.

Every problem is reported with its key path (``planner.particles: must be > 0``) through
:class:`gcs_loc.errors.MissionError`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from gcs_loc.errors import MissionError
from gcs_loc.mission.models import Mission

__all__ = ["load_mission", "parse_mission", "mission_schema", "MAX_MISSION_BYTES"]

# A mission is a few kB; anything this large is a mistake (or a YAML bomb in disguise).
MAX_MISSION_BYTES = 1 << 20
MAX_YAML_NODES = 200_000


def _key_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _message(err: dict[str, Any]) -> str:
    msg = str(err.get("msg", "invalid"))
    typ = err.get("type", "")
    ctx = err.get("ctx") or {}
    if typ == "extra_forbidden":
        return "unknown key"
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
        return msg[len("Value error, ") :]
    return msg[:1].lower() + msg[1:]


def _count_nodes(node: yaml.Node, limit: int) -> int:
    """Count YAML nodes following aliases, stopping at ``limit`` (guards against alias bombs)."""
    seen = 0
    stack = [node]
    while stack:
        n = stack.pop()
        seen += 1
        if seen > limit:
            return seen
        if isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                stack.append(k)
                stack.append(v)
        elif isinstance(n, yaml.SequenceNode):
            stack.extend(n.value)
    return seen


def parse_mission(text: str, path: str = "<string>") -> Mission:
    """Parse mission YAML text.

    Raises
    ------
    MissionError
        Not YAML, not a mapping, too large, or failing validation (every problem listed).
    """
    if len(text.encode("utf-8", errors="replace")) > MAX_MISSION_BYTES:
        raise MissionError(path, [("", f"file is larger than {MAX_MISSION_BYTES} bytes")])
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if root is not None and _count_nodes(root, MAX_YAML_NODES) > MAX_YAML_NODES:
            raise MissionError(path, [("", f"YAML expands to more than {MAX_YAML_NODES} nodes")])
        data = yaml.safe_load(text)
    except MissionError:
        raise
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise MissionError(path, [("", f"not valid YAML: {where}{problem}")]) from None
    except (RecursionError, ValueError, TypeError, OverflowError) as exc:
        raise MissionError(path, [("", f"not valid YAML: {type(exc).__name__}")]) from None
    if not isinstance(data, dict):
        kind = "empty" if data is None else f"a {type(data).__name__}"
        raise MissionError(path, [("", f"a mission must be a mapping of sections, got {kind}")])
    bad_keys = [k for k in data if not isinstance(k, str)]
    if bad_keys:
        raise MissionError(path, [("", f"top-level keys must be strings, got {bad_keys[0]!r}")])
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        problems = [(_key_path(e["loc"]), _message(e)) for e in exc.errors()]
        raise MissionError(path, problems) from None
    except (RecursionError, OverflowError) as exc:
        raise MissionError(path, [("", f"cannot be validated: {type(exc).__name__}")]) from None


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file.

    Raises
    ------
    MissionError
        Unreadable, not UTF-8, not YAML, or invalid.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_MISSION_BYTES:
            raise MissionError(str(p), [("", f"file is larger than {MAX_MISSION_BYTES} bytes")])
        raw = p.read_bytes()
    except MissionError:
        raise
    except OSError as exc:
        raise MissionError(str(p), [("", f"cannot read file: {exc.strerror or exc}")]) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionError(str(p), [("", f"not UTF-8 text (byte {exc.start})")]) from None
    return parse_mission(text, str(p))


def mission_schema() -> str:
    """JSON Schema of the mission file, for editors."""
    return json.dumps(Mission.model_json_schema(), indent=2)
