"""Line damage as a serial link does it: a flipped bit, a truncated line, two lines
glued together (a lost terminator).

Every damaged line is guaranteed invalid: bits are flipped only between ``$`` and
``*`` (so the XOR checksum always catches it) and never into CR/LF (which a framer
would split on); truncation removes at least the last character.
"""

from __future__ import annotations

import numpy as np

__all__ = ["KINDS", "corrupt_lines"]

KINDS = ("flip", "truncate", "glue")
_TERMINATORS = (0x0A, 0x0D)


def _flip(line: bytes, rng: np.random.Generator) -> bytes:
    star = line.rfind(b"*")
    end = star if star > 1 else len(line)
    if end <= 1:
        return line[:-1] if len(line) > 1 else b"\x00"
    buf = bytearray(line)
    pos = int(rng.integers(1, end))
    for bit in rng.permutation(8):
        new = buf[pos] ^ (1 << int(bit))
        if new not in _TERMINATORS:
            buf[pos] = new
            break
    return bytes(buf)


def corrupt_lines(
    lines: list[tuple[float, bytes]], fraction: float, rng: np.random.Generator
) -> tuple[list[tuple[float, bytes]], list[tuple[float, str]]]:
    """Damage about ``fraction`` of one stream's lines (time-ordered). Returns the new
    lines and (receive time, kind) of each damaged line. A glued pair becomes one line
    received when the second one ends."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"corrupt_fraction must be in [0, 1], got {fraction!r}")
    if fraction == 0.0:
        return list(lines), []
    out: list[tuple[float, bytes]] = []
    damaged: list[tuple[float, str]] = []
    hits = rng.random(len(lines)) < fraction
    kinds = rng.choice(KINDS, len(lines))
    i = 0
    while i < len(lines):
        t, line = lines[i]
        if not hits[i]:
            out.append((t, line))
            i += 1
            continue
        kind = str(kinds[i])
        if kind == "glue" and i + 1 < len(lines):
            t2, line2 = lines[i + 1]
            out.append((t2, line + line2))
            damaged.append((t2, kind))
            i += 2
            continue
        if kind == "truncate" and len(line) > 1:
            line = line[: int(rng.integers(1, len(line)))]
        else:
            kind = "flip"
            line = _flip(line, rng)
        out.append((t, line))
        damaged.append((t, kind))
        i += 1
    return out, damaged
