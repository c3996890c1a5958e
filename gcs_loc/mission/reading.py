"""Bounded reading of a mission file: bytes with a cap and a time-out, YAML with guards.

``docs/contracts.md`` §6.1: a mission is UTF-8 YAML of at most 1 MiB. The cap holds whatever
``stat()`` says (``/dev/zero``, a FIFO, a file that grows while it is read), a FIFO or other
slow source is given up after a time-out, aliases are followed only up to a node budget, and a
key given twice in one mapping is an error naming both lines.
"""

from __future__ import annotations

import os
import select
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from gcs_loc.errors import MissionError

__all__ = [
    "MAX_MISSION_BYTES",
    "MAX_YAML_NODES",
    "READ_TIMEOUT_S",
    "MAX_YAML_DEPTH",
    "YamlDocument",
    "read_bounded",
    "load_yaml",
    "key_text",
]

# A mission is a few kB; anything this large is a mistake (or a YAML bomb in disguise).
MAX_MISSION_BYTES = 1 << 20
# Nodes of the document with every alias expanded: the largest valid mission (250 vehicles,
# 1000 obstacles, a 1000-vertex geofence, 1000 segments) has about 21 000.
MAX_YAML_NODES = 25_000
# Wall seconds a FIFO, pipe or device is waited on before the read is given up.
READ_TIMEOUT_S = 5.0
# A mission is four levels deep; far deeper nesting only serves to exhaust the stack.
MAX_YAML_DEPTH = 64
_CHUNK = 1 << 16

_Loader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # type: ignore[assignment]


def _refuse(path: str, message: str) -> MissionError:
    return MissionError(path, [("", message)])


def read_bounded(path: str | Path, max_bytes: int = MAX_MISSION_BYTES,
                 timeout_s: float = READ_TIMEOUT_S) -> bytes:
    """Read at most ``max_bytes`` from ``path`` within ``timeout_s`` wall seconds.

    Parameters
    ----------
    path : str or Path
        A regular file, or a FIFO / pipe / device (read as a stream).
    max_bytes : int
        More than this is refused, however the file looks to ``stat()``.
    timeout_s : float
        A source with nothing more to read for this long (a FIFO nobody writes) is refused.

    Returns
    -------
    bytes

    Raises
    ------
    MissionError
        Unreadable, a directory, larger than ``max_bytes`` or too slow.
    """
    name = str(path)
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise _refuse(name, f"cannot read file: {exc.strerror or exc}") from None
    try:
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise _refuse(name, "cannot read file: it is a directory")
        chunks: list[bytes] = []
        total = 0
        poller = select.poll()  # no descriptor-number limit, unlike select()
        poller.register(fd, select.POLLIN | select.POLLHUP | select.POLLERR)
        while True:
            # readable: data, end of file, or (a FIFO) a writer that came and went
            if not poller.poll(max(0, int(timeout_s * 1000))):
                raise _refuse(name, f"nothing to read for {timeout_s:g} s (a FIFO or device "
                                    "nobody writes to?)")
            try:
                data = os.read(fd, min(_CHUNK, max_bytes + 1 - total))
            except BlockingIOError:
                continue
            if not data:
                return b"".join(chunks)
            chunks.append(data)
            total += len(data)
            if total > max_bytes:
                raise _refuse(name, f"file is larger than {max_bytes} bytes")
    except OSError as exc:
        raise _refuse(name, f"cannot read file: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


@dataclass(frozen=True)
class YamlDocument:
    """A parsed YAML document and the duplicate keys found in it.

    Attributes
    ----------
    data : Any
        The constructed document (the last value of a duplicated key wins).
    duplicates : list of (key_path, message)
        One problem per key given twice in one mapping, naming both lines.
    """

    data: Any
    duplicates: list[tuple[str, str]]


def key_text(part: object) -> str:
    """A key as it appears in a key path: as written, or quoted when it is empty, has spaces,
    dots, brackets or control characters (``origin.'\\r'``)."""
    text = str(part)
    plain = text and text.isprintable() and not any(c in text for c in " .[]'\"")
    return text if plain else repr(text)


def _join(prefix: str, part: str | int) -> str:
    if isinstance(part, int):
        return f"{prefix}[{part}]"
    return f"{prefix}.{key_text(part)}" if prefix else key_text(part)


class _Collection:
    """A mapping or sequence being built from the event stream."""

    __slots__ = ("obj", "path", "depth", "size", "anchor", "key", "key_line", "has_key", "lines",
                 "merges")

    def __init__(self, obj: dict[Any, Any] | list[Any], path: str, depth: int,
                 anchor: str | None) -> None:
        self.obj = obj
        self.path = path
        self.depth = depth
        self.size = 1
        self.anchor = anchor
        self.key: Any = None
        self.key_line = 0
        self.has_key = False
        self.lines: dict[Any, int] = {}
        self.merges: list[Any] = []

    def child_path(self) -> str:
        if isinstance(self.obj, list):
            return _join(self.path, len(self.obj))
        return _join(self.path, str(self.key)) if self.has_key else self.path


class _Builder:
    """Builds the document from YAML events in one pass, refusing as soon as a guard trips.

    Equivalent to ``yaml.safe_load`` for what a mission holds (scalars resolved and constructed
    by the safe loader's own rules, anchors, aliases and ``<<`` merges), but aliases count the
    nodes they stand for, nesting is capped, keys must be scalars, and a repeated key is noted
    with both lines.
    """

    def __init__(self, loader: yaml.SafeLoader, path: str, max_nodes: int) -> None:
        self.loader = loader
        self.where = path
        self.max_nodes = max_nodes
        self.count = 0
        self.stack: list[_Collection] = []
        self.anchors: dict[str, tuple[Any, int]] = {}
        self.duplicates: list[tuple[str, str]] = []
        self.root: Any = None
        self.scalars: dict[tuple[Any, ...], Any] = {}

    def _grow(self, n: int) -> None:
        self.count += n
        if self.count > self.max_nodes:
            raise _refuse(self.where, f"YAML expands to more than {self.max_nodes} nodes "
                                      "(aliases included)")

    def _attach(self, value: Any, size: int, line: int) -> None:
        if not self.stack:
            self.root = value
            return
        top = self.stack[-1]
        top.size += size
        if isinstance(top.obj, list):
            top.obj.append(value)
            return
        if not top.has_key:
            if isinstance(value, dict | list):
                raise _refuse(self.where, f"line {line}: a mapping key must be a scalar")
            top.key, top.has_key = value, True
            return
        key = top.key
        top.has_key = False
        if key == "<<":
            top.merges.append(value)
            return
        if key in top.lines:
            self.duplicates.append((_join(top.path, str(key)),
                                    f"duplicate key (lines {top.lines[key]} and {top.key_line}): "
                                    "the second would silently replace the first"))
        top.lines[key] = top.key_line
        top.obj[key] = value

    def _scalar(self, ev: yaml.ScalarEvent) -> Any:
        # scalars are immutable once constructed: a document repeats the same keys and
        # numbers, so each (tag, text, style) is resolved and constructed once
        memo = (ev.tag, ev.value, ev.implicit, ev.style)
        if memo in self.scalars:
            return self.scalars[memo]
        tag = ev.tag
        if tag is None or tag == "!":
            tag = self.loader.resolve(yaml.ScalarNode, ev.value, ev.implicit)
        if tag == "tag:yaml.org,2002:merge":
            value: Any = "<<"
        else:
            node = yaml.ScalarNode(tag, ev.value, ev.start_mark, ev.end_mark, ev.style)
            ctors = self.loader.yaml_constructors  # the safe loader's; None: unknown tag
            value = (ctors.get(tag) or ctors[None])(self.loader, node)
        self.scalars[memo] = value
        return value

    def feed(self, ev: yaml.Event) -> None:
        line = ev.start_mark.line + 1 if ev.start_mark is not None else 0
        if isinstance(ev, yaml.ScalarEvent | yaml.AliasEvent | yaml.CollectionStartEvent):
            top = self.stack[-1] if self.stack else None
            if top is not None and isinstance(top.obj, dict) and not top.has_key:
                top.key_line = line
        if isinstance(ev, yaml.ScalarEvent):
            self._grow(1)
            value = self._scalar(ev)
            if ev.anchor:
                self.anchors[ev.anchor] = (value, 1)
            self._attach(value, 1, line)
        elif isinstance(ev, yaml.AliasEvent):
            if ev.anchor not in self.anchors:
                raise _refuse(self.where, f"line {line}: alias *{ev.anchor} refers to no "
                                          "finished anchor (undefined or recursive)")
            value, size = self.anchors[ev.anchor]
            self._grow(size)
            self._attach(value, size, line)
        elif isinstance(ev, yaml.CollectionStartEvent):
            default = ("tag:yaml.org,2002:map" if isinstance(ev, yaml.MappingStartEvent)
                       else "tag:yaml.org,2002:seq")
            if ev.tag not in (None, "!", default):
                raise _refuse(self.where, f"line {line}: tag {ev.tag} is not allowed")
            self._grow(1)
            depth = self.stack[-1].depth + 1 if self.stack else 0
            if depth > MAX_YAML_DEPTH:
                raise _refuse(self.where, f"YAML nested deeper than {MAX_YAML_DEPTH} levels")
            path = self.stack[-1].child_path() if self.stack else ""
            obj: dict[Any, Any] | list[Any] = (
                {} if isinstance(ev, yaml.MappingStartEvent) else [])
            self.stack.append(_Collection(obj, path, depth, ev.anchor))
        elif isinstance(ev, yaml.CollectionEndEvent):
            done = self.stack.pop()
            if isinstance(done.obj, dict):
                self._merge(done, line)
            if done.anchor:
                self.anchors[done.anchor] = (done.obj, done.size)
            self._attach(done.obj, done.size, line)

    def _merge(self, done: _Collection, line: int) -> None:
        for merged in done.merges:
            for src in merged if isinstance(merged, list) else [merged]:
                if not isinstance(src, dict):
                    raise _refuse(self.where, f"line {line}: a << merge needs a mapping")
                for k, v in src.items():
                    done.obj.setdefault(k, v)  # type: ignore[union-attr]


def load_yaml(text: str, path: str, max_nodes: int = MAX_YAML_NODES) -> YamlDocument:
    """Compose ``text`` once, check it, then construct it (safe loader only).

    Raises
    ------
    MissionError
        Not YAML, or more than ``max_nodes`` nodes once aliases are expanded.
    """
    loader = _Loader(text)
    builder = _Builder(loader, path, max_nodes)
    try:
        started = False
        while loader.check_event():
            ev = loader.get_event()
            if isinstance(ev, yaml.DocumentStartEvent):
                if started:
                    raise _refuse(path, "holds more than one YAML document")
                started = True
            builder.feed(ev)
        return YamlDocument(builder.root, builder.duplicates)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise _refuse(path, f"not valid YAML: {where}{' '.join(str(problem).split())}") from None
    except (RecursionError, ValueError, TypeError, OverflowError) as exc:
        raise _refuse(path, f"not valid YAML: {type(exc).__name__}") from None
    finally:
        loader.dispose()
