"""RViz markers (visualization_msgs/MarkerArray) of the fixes and of the EKF track.

fix_node: the last ``markers_history`` pings that had an estimate, each a sphere at the
estimate (namespace ``fixes``) and its 2-sigma CRLB ellipse, horizontal, at the estimate's
depth (``crlb_2sigma``), coloured by the ping's status (:data:`STATUS_COLOURS`).
ekf_node: the filtered track (``ekf_track``, a line strip of the last ``track_length``
states) and the current 2-sigma horizontal ellipse (``ekf_2sigma``), coloured by the
filter's health (:data:`HEALTH_COLOURS`).

fix_node sends each ping's two markers alone (:meth:`FixMarkers.add`), with ids that cycle
through ``markers_history`` slots, so that RViz replaces the oldest: the cost per ping stays
that of two markers whatever the history (the whole array, :meth:`FixMarkers.message`, is
for a display that joins late or a reset, which sends a DELETEALL first).  ekf_node's arrays
start with a DELETEALL marker, so each one replaces the last whole.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, Iterable

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

__all__ = ["ELLIPSE_SIGMAS", "FixMarkers", "HEALTH_COLOURS", "STATUS_COLOURS",
           "ellipse_points", "track_markers"]

#: the ellipses are drawn at this many sigmas (2: about 86 % of a 2-D Gaussian)
ELLIPSE_SIGMAS = 2.0
#: RGB of each ping status (other statuses: grey)
STATUS_COLOURS = {"ok": (0.1, 0.8, 0.2), "ambiguous": (1.0, 0.55, 0.0),
                  "bad_fit": (0.9, 0.1, 0.1), "unobservable": (0.95, 0.85, 0.1)}
#: RGB of each filter health state
HEALTH_COLOURS = {"ok": (0.1, 0.6, 1.0), "degraded": (0.95, 0.85, 0.1),
                  "lost": (0.9, 0.1, 0.1)}
_GREY = (0.6, 0.6, 0.6)
_SEGMENTS = 48


def ellipse_points(center: Any, covariance: Any, sigmas: float = ELLIPSE_SIGMAS
                   ) -> np.ndarray | None:
    """Closed outline of the ``sigmas``-sigma ellipse of a horizontal covariance.

    Parameters
    ----------
    center : (3,) m, map frame (the outline lies at its z)
    covariance : (2, 2) or larger (its x, y block is used), m^2

    Returns
    -------
    (49, 3) ndarray of map-frame points (first = last), or None when the covariance is not
    finite and positive semi-definite.
    """
    c = np.asarray(center, dtype=float).reshape(3)
    cov = np.asarray(covariance, dtype=float)[:2, :2]
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(cov))):
        return None
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    if w[0] < -1e-12 * max(abs(w[1]), 1.0):
        return None
    a = np.linspace(0.0, 2.0 * math.pi, _SEGMENTS + 1)
    unit = np.stack([np.cos(a), np.sin(a)], axis=1)
    xy = unit * (sigmas * np.sqrt(np.maximum(w, 0.0))) @ v.T
    return np.column_stack([xy + c[:2], np.full(a.size, c[2])])


def _marker(kind: int, ns: str, mid: int, frame_id: str, stamp_ns: int,
            rgb: tuple[float, float, float], scale: float) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = float(scale)
    m.color = ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=1.0)
    return m


def _points(xyz: Iterable[Any]) -> list[Point]:
    return [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in xyz]


def _delete_all(frame_id: str) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.action = Marker.DELETEALL
    return m


class FixMarkers:
    """The recent pings' estimates and their 2-sigma CRLB ellipses (module docstring).

    Parameters
    ----------
    frame_id : the map frame
    history : how many pings are shown
    sphere_m : diameter of the estimate's sphere (m)
    """

    def __init__(self, frame_id: str, history: int, sphere_m: float = 1.0) -> None:
        self.frame_id = frame_id
        self.sphere_m = sphere_m
        self.history = int(history)
        self._items: deque[list[Marker]] = deque(maxlen=self.history)
        self._count = 0

    def __len__(self) -> int:
        return len(self._items)

    def add(self, stamp_ns: int, position: Any, covariance: Any, status: str
            ) -> MarkerArray | None:
        """Add one estimate (position (3,), m; covariance (3, 3), m^2, map frame); its
        markers (a sphere, and the ellipse where the covariance allows) in the next slot, or
        None (not added) when either is not finite."""
        p = np.asarray(position, dtype=float).reshape(3)
        c = np.asarray(covariance, dtype=float)
        if not (np.all(np.isfinite(p)) and c.ndim == 2 and c.shape[0] >= 2
                and np.all(np.isfinite(c))):
            return None
        slot = self._count % self.history
        self._count += 1
        rgb = STATUS_COLOURS.get(str(status), _GREY)
        sphere = _marker(Marker.SPHERE, "fixes", slot, self.frame_id, stamp_ns, rgb,
                         self.sphere_m)
        sphere.pose.position = Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        ring = _marker(Marker.LINE_STRIP, "crlb_2sigma", slot, self.frame_id, stamp_ns, rgb,
                       0.15)
        outline = ellipse_points(p, c)
        if outline is None:
            ring.action = Marker.DELETE  # the slot's older ellipse must not stay
        else:
            ring.points = _points(outline)
        markers = [sphere, ring]
        self._items.append(markers)
        out = MarkerArray()
        out.markers = markers
        return out

    def clear(self) -> MarkerArray:
        """Forget every estimate; the DELETEALL array that clears a display."""
        self._items.clear()
        self._count = 0
        out = MarkerArray()
        out.markers = [_delete_all(self.frame_id)]
        return out

    def message(self) -> MarkerArray:
        """The MarkerArray of every estimate held (DELETEALL first), oldest first."""
        out = MarkerArray()
        out.markers = [_delete_all(self.frame_id)] + [
            m for pair in list(self._items) for m in pair]  # a copy: clear() may race
        return out


def track_markers(frame_id: str, stamp_ns: int, track: Any, position: Any,
                  covariance: Any, health: str) -> MarkerArray:
    """The EKF's track and current 2-sigma ellipse (module docstring).

    Parameters
    ----------
    track : (N, 3) positions, m, map frame, oldest first
    position : (3,) current position; covariance : (>= 2, >= 2) its covariance, m^2
    health : 'ok', 'degraded' or 'lost'
    """
    rgb = HEALTH_COLOURS.get(health, _GREY)
    out = MarkerArray()
    out.markers.append(_delete_all(frame_id))
    pts = np.asarray(track, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] >= 2:
        m = _marker(Marker.LINE_STRIP, "ekf_track", 0, frame_id, stamp_ns, rgb, 0.3)
        m.points = _points(pts)
        out.markers.append(m)
    outline = ellipse_points(position, covariance)
    if outline is not None:
        m = _marker(Marker.LINE_STRIP, "ekf_2sigma", 0, frame_id, stamp_ns, rgb, 0.2)
        m.points = _points(outline)
        out.markers.append(m)
    return out
