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


# to_geodetic re-linearises the exact transform when the point is this far from the last
# reference: the neglected second-order term is ~d²/R ≈ 2e-5 m at 10 m, far below the
# 1e-9° (0.1 mm) the pose carries, and it saves ~4 µs of pyproj per pose.
_RELINEARISE_M = 10.0


class LocalFrame:
    """East/north metres about a datum; the up component is dropped (a ground robot)."""

    __slots__ = ("_fwd", "_inv", "_ref", "datum")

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
        # (east, north, lat, lon, ∂lat/∂e, ∂lat/∂n, ∂lon/∂e, ∂lon/∂n) at a reference point.
        self._ref: tuple[float, ...] | None = None

    def to_local(self, lat: float, lon: float, alt: float | None = None) -> tuple[float, float]:
        """(east, north) in metres of a point at lat/lon (alt defaults to the datum's)."""
        h = self.datum.alt if alt is None else alt
        e, n, _u = self._fwd(lon, lat, h)
        return e, n

    def to_geodetic(self, east: float, north: float) -> tuple[float, float]:
        """(lat, lon) in degrees of the point east/north of the datum at the datum's height.

        Linearised about a reference point within 10 m (see _RELINEARISE_M), exact to
        better than 1e-10°; :meth:`to_geodetic_exact` is the full transform.
        """
        ref = self._ref
        if ref is not None:
            # Once per pose: one unpacking, not eight subscripts.
            e0, n0, lat0, lon0, lat_e, lat_n, lon_e, lon_n = ref
            de = east - e0
            dn = north - n0
            if -_RELINEARISE_M < de < _RELINEARISE_M and -_RELINEARISE_M < dn < _RELINEARISE_M:
                return lat0 + lat_e * de + lat_n * dn, lon0 + lon_e * de + lon_n * dn
        lat, lon = self.to_geodetic_exact(east, north)
        # Central differences over ±1 m: exact to rounding for a function this smooth.
        la_e1, lo_e1 = self.to_geodetic_exact(east + 1.0, north)
        la_e0, lo_e0 = self.to_geodetic_exact(east - 1.0, north)
        la_n1, lo_n1 = self.to_geodetic_exact(east, north + 1.0)
        la_n0, lo_n0 = self.to_geodetic_exact(east, north - 1.0)
        self._ref = (
            east,
            north,
            lat,
            lon,
            0.5 * (la_e1 - la_e0),
            0.5 * (la_n1 - la_n0),
            0.5 * (lo_e1 - lo_e0),
            0.5 * (lo_n1 - lo_n0),
        )
        return lat, lon

    def to_geodetic_exact(self, east: float, north: float) -> tuple[float, float]:
        """(lat, lon) through the full pyproj transform.

        The point is taken on the datum's tangent plane (up = 0): for the tens of metres to
        kilometres a robot drives, the height difference this implies is far below GNSS
        noise in the horizontal result.
        """
        lon, lat, _h = self._inv(east, north, 0.0, direction="INVERSE")
        return lat, lon
