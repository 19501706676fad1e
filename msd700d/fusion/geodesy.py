"""Geodetic (WGS84 lat/lon/h) ↔ local east/north about a datum.

Exact topocentric ENU through pyproj (geodetic → ECEF → rotation at the datum), not a
flat-earth shortcut: the shortcut is off by ~1 m at 10 km, this by nanometres.
"""

from __future__ import annotations

from dataclasses import dataclass

from pyproj import Transformer


@dataclass(frozen=True, slots=True)
class Datum:
    lat: float
    lon: float
    alt: float = 0.0


class LocalFrame:
    """East/north metres about a datum; the up component is dropped (a ground robot)."""

    __slots__ = ("_fwd", "_inv", "datum")

    def __init__(self, datum: Datum) -> None:
        self.datum = datum
        pipeline = (
            "+proj=pipeline +step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={datum.lat!r} "
            f"+lon_0={datum.lon!r} +h_0={datum.alt!r}"
        )
        t = Transformer.from_pipeline(pipeline)
        self._fwd = t.transform
        self._inv = t.transform

    def to_local(self, lat: float, lon: float, alt: float | None = None) -> tuple[float, float]:
        """(east, north) in metres of a point at lat/lon (alt defaults to the datum's)."""
        h = self.datum.alt if alt is None else alt
        e, n, _u = self._fwd(lon, lat, h)
        return e, n

    def to_geodetic(self, east: float, north: float) -> tuple[float, float]:
        """(lat, lon) in degrees of the point east/north of the datum at the datum's height.

        The point is taken on the datum's tangent plane (up = 0): for the tens of metres to
        kilometres a robot drives, the height difference this implies is far below GNSS
        noise in the horizontal result.
        """
        lon, lat, _h = self._inv(east, north, 0.0, direction="INVERSE")
        return lat, lon
