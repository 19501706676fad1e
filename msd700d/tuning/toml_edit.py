"""Change a few keys of a TOML config text in place, keeping everything else.

The operator's file is theirs: its comments, order and layout stay; a changed line keeps
its key and gets the new value and a ``# tuned: old → new`` comment; a key the file does
not have yet goes at the end of its table (the table is created at the end of the file
when missing). Handles what config files are made of — ``[table]`` headers and
``key = value`` lines; anything the edit cannot place exactly (a key set inline or as a
dotted key elsewhere) is an error rather than a silently wrong file.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from typing import Any

from ..config import toml_value

_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\s-]+?)\s*\]\s*(#.*)?$")
_KEYLINE = re.compile(r"^(\s*)([A-Za-z0-9_-]+)(\s*=\s*)(.*)$")


class TomlEditError(ValueError):
    pass


def _value_and_comment(rest: str) -> tuple[str, str]:
    """Split what follows ``=`` into the value and an inline comment (a ``#`` outside a
    string starts it)."""
    quote = None
    i = 0
    while i < len(rest):
        ch = rest[i]
        if quote:
            if ch == "\\" and quote == '"':
                i += 1
            elif ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return rest[:i].rstrip(), rest[i + 1 :].strip()
        i += 1
    return rest.rstrip(), ""


def _fmt(v: Any) -> str:
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return f"{v:.1f}"
    return toml_value(v)


def set_keys(text: str, changes: Mapping[str, tuple[Any, Any]]) -> str:
    """``text`` with each dotted key in ``changes`` set to its new value.

    ``changes`` maps "section.sub.key" to (old, new); old is what the comment shows
    (the value the file had, or its default when the file did not have it)."""
    lines = text.splitlines()
    tables: dict[str, tuple[int, int]] = {}  # table → (header line, last key line)
    current = ""
    last_content = -1
    header_at = -1
    keys_at: dict[str, int] = {}
    for i, line in enumerate(lines):
        h = _HEADER.match(line)
        if h and not line.lstrip().startswith("[["):
            if current or header_at >= 0:
                tables[current] = (header_at, last_content)
            current = re.sub(r"\s+", "", h.group(1))
            header_at = last_content = i
            continue
        k = _KEYLINE.match(line)
        if k:
            keys_at[f"{current}.{k.group(2)}" if current else k.group(2)] = i
            last_content = i
    tables[current] = (header_at, last_content)

    inserts: dict[int, list[str]] = {}  # after line index → new lines
    appended: dict[str, list[str]] = {}
    for name, (old, new) in changes.items():
        table, _, key = name.rpartition(".")
        note = f"# tuned: {_fmt(old)} → {_fmt(new)}"
        if name in keys_at:
            i = keys_at[name]
            m = _KEYLINE.match(lines[i])
            assert m is not None
            _, comment = _value_and_comment(m.group(4))
            tail = f"{note}; {comment}" if comment else note
            lines[i] = f"{m.group(1)}{key}{m.group(3)}{_fmt(new)}  {tail}"
        elif table in tables and tables[table][0] >= 0:
            inserts.setdefault(tables[table][1], []).append(f"{key} = {_fmt(new)}  {note}")
        else:
            appended.setdefault(table, []).append(f"{key} = {_fmt(new)}  {note}")
    out: list[str] = []
    for i, line in enumerate(lines):
        out.append(line)
        out.extend(inserts.get(i, []))
    for table, new_lines in appended.items():
        if out and out[-1].strip():
            out.append("")
        out.append(f"[{table}]")
        out.extend(new_lines)
    result = "\n".join(out) + "\n"
    _verify(result, changes)
    return result


def _verify(text: str, changes: Mapping[str, tuple[Any, Any]]) -> None:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TomlEditError(
            f"cannot place {', '.join(changes)} in the config file: the edit is not valid "
            f"TOML ({e}); is a key set inline or as a dotted key?"
        ) from None
    for name, (_, new) in changes.items():
        node: Any = data
        for part in name.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node != new:
            raise TomlEditError(
                f"cannot place {name} in the config file (is it set inline or as a dotted key?)"
            )
