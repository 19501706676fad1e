"""Counting every frame: nothing a decoder is fed may vanish without a count.

Each decoder owns a :class:`Tally`. Every frame fed to it increments exactly one key:
``used`` (it produced a message), ``ignored:<reason>`` (well-formed but not for us, e.g.
an unknown or proprietary NMEA sentence) or ``rejected:<reason>`` (bad: checksum,
syntax, range …). So ``frames == used + ignored + rejected`` always holds, and the status
and the replay summary can show where every frame went.
"""

from __future__ import annotations

from collections import Counter


class Tally(Counter[str]):
    """A Counter with the used/ignored/rejected convention spelled out."""

    def used(self) -> None:
        self["used"] += 1

    def ignored(self, reason: str) -> None:
        self["ignored:" + reason] += 1

    def rejected(self, reason: str) -> None:
        self["rejected:" + reason] += 1

    @property
    def frames(self) -> int:
        return sum(self.values())

    def by_kind(self, kind: str) -> dict[str, int]:
        """``{reason: count}`` for kind ``"ignored"`` or ``"rejected"``."""
        prefix = kind + ":"
        return {k[len(prefix) :]: v for k, v in sorted(self.items()) if k.startswith(prefix)}
