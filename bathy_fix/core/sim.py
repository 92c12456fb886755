"""Simulated AUV missions over a bathymetry map: truth, INS, IMU, DVL, depth and multibeam.

Pure (numpy, no ROS, no rosbags): :func:`simulate` returns a :class:`Simulation` whose
:meth:`~Simulation.arrivals` is the stream of typed events (NamedTuples), each with the time
it arrives, that the bag writer (:mod:`bathy_fix.bag.writer`) and the live ``sim_node`` both
consume.

Frames and conventions (design §2)
----------------------------------
* Positions are in the map frame (the map's projected CRS: x grid east, y grid north, z up).
* Attitudes (INS, IMU and ground truth alike) are ROS quaternions ``(x, y, z, w)``,
  ``base_link`` (FLU) -> **true-north** ENU, as a real INS reports them: the map frame differs
  by the grid convergence ``eta`` (:func:`bathy_fix.core.frames.grid_convergence`), so a
  consumer that ignores ``eta`` sees a heading error of about 1.6 deg on the demo map.
* Velocities and angular rates are in ``base_link`` (FLU), m/s and rad/s.
* Times are float seconds since the start of the mission (``t = 0`` at the first sample);
  :attr:`SimConfig.epoch_ns` is the absolute start that bag writers and nodes add.

The vehicle
-----------
A horizontal :class:`Path` (straight segments joined by circular arcs: :func:`straight_run`,
:func:`lawnmower`, :func:`waypoint_path`) flown at constant horizontal ``speed``, either at
constant ``altitude`` above the seafloor (the seafloor along the track low-passed over
``terrain_smoothing`` m, as an altitude controller holds it, with at least ``min_clearance``
m kept everywhere) or at constant ``depth``.  The true heading follows the track (grid
bearing minus ``eta``) plus a small crab; pitch follows the climb angle, roll the bank of a
coordinated turn; all three carry smooth attitude noise (sums of random sinusoids, periods
3-40 s, RMS ``attitude_noise_deg``), so the true attitude is never exactly level.

Sensors
-------
* **Multibeam** (:class:`SonarModel`; the paper's configuration): the paper's forward-looking cone,
  48 beams at 15 deg depression over a 120 deg fan at 2.5 deg spacing (or a plane of beams
  tilted by the mount).  Ranges are the exact ray-cast distances (BathymetryMap.raycast) from
  the true pose with noise: Gaussian or Laplace with ``sigma = range_cv * range``; a fraction
  of gross outliers (early or late false detections); weaker beams at the end of the scan as
  in Sarma 2007's Fig. 3 (beams numbered above 35 have a lower SNR: more noise and more
  dropouts); more dropouts beyond half the maximum range.  NaN = no return (no hit, beyond
  ``max_range``, or a dropout).  Ping times are offset from the INS clock.
  A sound-speed error scales every sonar range by ``SonarModel.range_scale`` (the sonar's
  assumed over the water's sound speed; design §3.8).
* **A seafloor finer than the map** (``SimConfig.truth_resolution``, :func:`finer_truth`):
  the ranges (sonar and DVL) come from a truth surface on a finer grid, the map's spline
  plus sub-grid relief, while the estimator matches the map; the map error is that relief.
* **DVL altitude** (:class:`DvlModel`): a ray straight down (world -z) from the DVL lever
  arm, sigma 0.1 m; NaN beyond its range.  On its own clock, or sampled at the pings'
  stamps.
* **Depth**: the vehicle's z below the sea surface (:class:`SeaSurface`: at the map datum
  by default, or offset from it with a tide) with sigma ``InsModel.depth_sigma``.
* **INS** (:class:`InsModel`): dead reckoning of the measured body velocity with the
  measured attitude, both corrupted as in a real INS/DVL: a constant heading bias (the INS
  yaw is ``true yaw + b``, counter-clockwise; 0.05 deg), a yaw misalignment of the measured
  velocity (0.4 deg) and a velocity scale error (measured speed = ``(1 + s)`` true speed,
  0.6 %), all of random sign, random walks of bias and scale, white velocity and attitude
  noise, and an initial position offset (15 m by default, random direction).  A straight run
  drifts by about 1 % of the distance travelled on top of the initial offset; the heading the
  sonar beams are pointed with is good to 0.05 deg, as a navigation-grade INS's is.
  Horizontal position is dead reckoned; z is the pressure depth (relative to the sea
  surface).  The reported pose covariance grows as ``sigma0^2 + (drift_fraction *
  distance)^2`` per horizontal axis (or is not reported: all zeros).  The twist carries the
  vehicle's heave, or not (:attr:`InsModel.twist_heave`).
* **IMU**: the INS attitude, body rates and specific force (gravity included, FLU).
* **Ground truth**: the true pose and body velocity.

Timing
------
Every message is stamped with the time it was measured and, by default, arrives (its bag log
time) at that instant, in stamp order.  :attr:`SimConfig.perturbations` changes that per
stream (``"truth"``, ``"ins"``, ``"imu"``, ``"depth"``, ``"dvl"``, ``"scan"``):
:class:`Delay` (transport delay: e.g. a DVL written after the scan of the same instant),
:class:`Dropout` (a window with no messages), :class:`StampShift` (a vehicle clock step, or a
driver stamping on receipt) and :class:`OutOfOrder` (an occasional message arriving after
its successor).  The ground truth stays in the map frame, at the true time of each stamp.

Rates (defaults): INS, IMU and ground truth 10 Hz; DVL 5 Hz; sonar 2 Hz.  2 Hz is the
default ping rate because a 15-deg forward-looking cone at 20 m altitude sees the seafloor
about 80 m ahead, so one ping takes at least 0.1 s of two-way travel and real forward-looking
multibeams run at 2-10 Hz; 2 Hz also keeps the demo replay within the time budget.  The bench
(bench/replay_speed.py) uses 10 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Iterator, NamedTuple, Sequence, Union

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..errors import MapError
from . import frames
from .bathymetry import BathymetryMap

__all__ = [
    "GRAVITY",
    "STREAMS",
    "Arc",
    "Arrival",
    "Delay",
    "DepthSample",
    "Dropout",
    "DvlAltitude",
    "DvlModel",
    "Event",
    "GroundTruth",
    "ImuSample",
    "InsModel",
    "InsOdom",
    "Line",
    "OutOfOrder",
    "Path",
    "PathSample",
    "Perturbation",
    "SeaSurface",
    "SimConfig",
    "Simulation",
    "SonarModel",
    "SonarScan",
    "StampShift",
    "TruthState",
    "demo_config",
    "demo_path",
    "finer_truth",
    "lawnmower",
    "map_lawnmower",
    "simulate",
    "straight_run",
    "subgrid_relief",
    "waypoint_path",
]

#: Standard gravity (m/s^2), for the IMU specific force.
GRAVITY = 9.80665


# =========================================================================== validation
def _pos(name: str, v: Any, allow_zero: bool = False) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'} and finite, "
                         f"got {v!r}")
    return f


def _finite(name: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return f


def _frac(name: str, v: Any) -> float:
    f = _pos(name, v, allow_zero=True)
    if f >= 1:
        raise ValueError(f"{name} must be in [0, 1), got {v!r}")
    return f


def _vec(name: str, v: Any, n: int = 3) -> tuple[float, ...]:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {v!r}")
    return tuple(float(x) for x in a)


# =========================================================================== paths
class PathSample(NamedTuple):
    """Horizontal path at arclengths ``s``.

    Attributes
    ----------
    x, y : ndarray, m, map frame
    bearing : ndarray, rad, grid bearing of the track (clockwise from grid north)
    curvature : ndarray, 1/m, positive when turning right (clockwise seen from above)
    """

    x: np.ndarray
    y: np.ndarray
    bearing: np.ndarray
    curvature: np.ndarray


@dataclass(frozen=True)
class Line:
    """Straight segment from ``(x0, y0)`` along grid ``bearing`` (rad) for ``length`` m."""

    x0: float
    y0: float
    bearing: float
    length: float

    def at(self, s: np.ndarray) -> PathSample:
        return PathSample(self.x0 + s * math.sin(self.bearing),
                          self.y0 + s * math.cos(self.bearing),
                          np.full_like(s, self.bearing), np.zeros_like(s))

    @property
    def end(self) -> tuple[float, float, float]:
        e = self.at(np.array([self.length]))
        return float(e.x[0]), float(e.y[0]), self.bearing


@dataclass(frozen=True)
class Arc:
    """Circular arc from ``(x0, y0)`` with initial grid ``bearing`` (rad), signed curvature
    ``curvature`` (1/m, > 0 turns right) and ``length`` m."""

    x0: float
    y0: float
    bearing: float
    curvature: float
    length: float

    def at(self, s: np.ndarray) -> PathSample:
        k, b0 = self.curvature, self.bearing
        b = b0 + k * s
        x = self.x0 + (math.cos(b0) - np.cos(b)) / k
        y = self.y0 + (np.sin(b) - math.sin(b0)) / k
        return PathSample(x, y, b, np.full_like(s, k))

    @property
    def end(self) -> tuple[float, float, float]:
        e = self.at(np.array([self.length]))
        return float(e.x[0]), float(e.y[0]), self.bearing + self.curvature * self.length


Segment = Union[Line, Arc]


class Path:
    """A horizontal path: segments (:class:`Line`, :class:`Arc`) joined end to start,
    parametrised by arclength s (m).  Beyond the ends, the first / last segment is extended.

    Parameters
    ----------
    segments : sequence of Line / Arc, each of positive length
    """

    def __init__(self, segments: Sequence[Segment]) -> None:
        segs = [s for s in segments if s.length > 1e-9]
        if not segs:
            raise ValueError("segments must contain at least one segment of positive length")
        for a, b in zip(segs, segs[1:]):
            xe, ye, _ = a.end
            if math.hypot(xe - b.x0, ye - b.y0) > 1e-6:
                raise ValueError(f"segments are not continuous: {a} ends at ({xe:.3f}, "
                                 f"{ye:.3f}), the next starts at ({b.x0:.3f}, {b.y0:.3f})")
        self.segments = tuple(segs)
        self._starts = np.concatenate([[0.0], np.cumsum([s.length for s in segs])])

    @property
    def length(self) -> float:
        """Total arclength (m)."""
        return float(self._starts[-1])

    def sample(self, s: Any) -> PathSample:
        """Positions, bearings and curvatures at arclengths ``s`` (any shape, m)."""
        s = np.asarray(s, dtype=float)
        flat = s.reshape(-1)
        idx = np.clip(np.searchsorted(self._starts, flat, side="right") - 1, 0,
                      len(self.segments) - 1)
        out = [np.empty(flat.shape) for _ in range(4)]
        for i, seg in enumerate(self.segments):
            sel = idx == i
            if np.any(sel):
                part = seg.at(flat[sel] - self._starts[i])
                for o, p in zip(out, part):
                    o[sel] = p
        return PathSample(*(o.reshape(s.shape) for o in out))

    def __repr__(self) -> str:
        return f"Path({len(self.segments)} segments, {self.length:.1f} m)"


def straight_run(start: Sequence[float], end: Sequence[float]) -> Path:
    """A straight run from ``start`` (x, y) to ``end`` (x, y), map frame (m)."""
    x0, y0 = _vec("start", start, 2)
    x1, y1 = _vec("end", end, 2)
    length = math.hypot(x1 - x0, y1 - y0)
    if length <= 0:
        raise ValueError("start and end must differ")
    return Path([Line(x0, y0, math.atan2(x1 - x0, y1 - y0), length)])


def waypoint_path(points: Sequence[Sequence[float]], turn_radius: float) -> Path:
    """Straight legs through ``points`` (N, 2) with each corner rounded by an arc.

    Parameters
    ----------
    points : (N, 2) array_like, m, map frame; N >= 2, consecutive points distinct
    turn_radius : float, m; the tangent length ``R tan(phi / 2)`` of each corner (turn angle
        phi) must fit in the legs on either side (a 180-deg reversal is not a corner: split it
        into two 90-deg corners, as :func:`lawnmower` does)
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be a finite (N >= 2, 2) array, got shape {p.shape}")
    R = _pos("turn_radius", turn_radius)
    d = np.diff(p, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    if np.any(lengths <= 1e-9):
        bad = np.flatnonzero(lengths <= 1e-9).tolist()
        raise ValueError(f"points has repeated consecutive points (legs {bad})")
    bearings = np.arctan2(d[:, 0], d[:, 1])
    n = len(lengths)
    turn = np.zeros(n + 1)  # signed turn at each vertex (right +)
    tan_len = np.zeros(n + 1)
    for i in range(1, n):
        phi = (bearings[i] - bearings[i - 1] + math.pi) % (2 * math.pi) - math.pi
        if abs(abs(phi) - math.pi) < 1e-9:
            raise ValueError(f"points turn back by 180 deg at vertex {i}: add a crossing leg")
        turn[i] = phi
        tan_len[i] = R * math.tan(abs(phi) / 2)
    segs: list[Segment] = []
    for i in range(n):
        straight = lengths[i] - tan_len[i] - tan_len[i + 1]
        if straight < -1e-6:
            raise ValueError(f"turn_radius {R} m is too large for leg {i} ({lengths[i]:.1f} m)")
        if segs:
            x0, y0, _ = segs[-1].end
        else:
            x0, y0 = float(p[0, 0]), float(p[0, 1])
        segs.append(Line(x0, y0, float(bearings[i]), max(straight, 0.0)))
        if i < n - 1 and turn[i + 1] != 0:
            xe, ye, _ = segs[-1].end
            phi = turn[i + 1]
            segs.append(Arc(xe, ye, float(bearings[i]), math.copysign(1.0 / R, phi),
                            abs(phi) * R))
    # rebuild the chain exactly end-to-start (rounding in zero-length lines)
    chain: list[Segment] = []
    for s in segs:
        if chain:
            xe, ye, _ = chain[-1].end
            s = replace(s, x0=xe, y0=ye)
        chain.append(s)
    return Path(chain)


def lawnmower(origin: Sequence[float], bearing_deg: float, leg_length: float,
              spacing: float, n_legs: int, first_turn: str = "right") -> Path:
    """A lawnmower survey: ``n_legs`` parallel legs of ``leg_length`` joined by semicircular
    turns (outside the legs), turning alternately right and left.

    Parameters
    ----------
    origin : (2,) start of the first leg, map frame (m)
    bearing_deg : grid bearing of the first leg (deg, clockwise from grid north)
    leg_length : length of each leg (m)
    spacing : distance between legs (m); the turns are semicircles of radius spacing / 2
    n_legs : number of legs (>= 1)
    first_turn : "right" or "left"
    """
    x0, y0 = _vec("origin", origin, 2)
    L = _pos("leg_length", leg_length)
    S = _pos("spacing", spacing)
    if isinstance(n_legs, bool) or int(n_legs) != n_legs or n_legs < 1:
        raise ValueError(f"n_legs must be a positive integer, got {n_legs!r}")
    if first_turn not in ("right", "left"):
        raise ValueError(f"first_turn must be 'right' or 'left', got {first_turn!r}")
    b = math.radians(float(bearing_deg))
    turn = 1.0 if first_turn == "right" else -1.0      # curvature sign of the first turn
    R = S / 2.0
    segs: list[Segment] = []
    x, y, brg = x0, y0, b
    for k in range(int(n_legs)):
        segs.append(Line(x, y, brg, L))
        x, y, brg = segs[-1].end
        if k < n_legs - 1:
            segs.append(Arc(x, y, brg, turn / R, math.pi * R))
            x, y, brg = segs[-1].end
            turn = -turn
    return Path(segs)


def map_lawnmower(bmap: BathymetryMap, duration: float, speed: float = 1.5,
                  margin: float = 100.0, spacing: float = 50.0) -> Path:
    """A lawnmower centred on ``bmap`` (east-west legs), long enough for ``duration`` s.

    The legs span the map's width less ``margin`` on each side; as many legs as the duration
    needs are stacked northwards from the map's south edge plus ``margin``.
    """
    xmin, ymin, xmax, ymax = bmap.bounds
    leg = (xmax - xmin) - 2 * margin
    if leg <= spacing:
        raise MapError(f"map {bmap.source} is too small ({xmax - xmin:.0f} m wide) for a "
                       f"lawnmower with {margin:.0f} m margins")
    need = _pos("duration", duration) * _pos("speed", speed)
    per_leg = leg + math.pi * spacing / 2
    n = max(1, math.ceil((need + 1.0) / per_leg))
    if ymin + margin + (n - 1) * spacing > ymax - margin:
        raise MapError(f"map {bmap.source} is too small for {duration:g} s of lawnmower at "
                       f"{speed:g} m/s ({n} legs of {leg:.0f} m, {spacing:g} m apart)")
    return lawnmower((xmin + margin, ymin + margin), 90.0, leg, spacing, n, first_turn="left")


# =========================================================================== sensor models
@dataclass(frozen=True)
class SonarModel:
    """Forward-looking multibeam (defaults: the paper's Reson 7012 setting).

    Attributes
    ----------
    geometry : "cone" (beams at one depression, the paper's beam model), "plane" (beams in
        the sonar's x-y plane, tilted by ``mount_rpy_deg``) or "vectors" (``beam_vectors``)
    n_beams : number of beams (with "vectors": the number of ``beam_vectors``)
    beam_vectors : with "vectors": the beams, 3 numbers (x, y, z) per beam in sonar_link
        (FLU), normalised here; e.g. a 4-beam Janus DVL,
        :func:`bathy_fix.core.sensors.janus_beams`
    points : True: each ping is sent as the detections (``range * beam``, sonar_link) of a
        PointCloud2, as a DVL reporting its beams' bottom ranges does, instead of a LaserScan
    depression_deg : cone depression below the sonar's x-y plane (deg, positive down)
    spacing_deg : azimuth spacing (deg); the fan spans ``n_beams * spacing_deg`` centred
        ahead (48 x 2.5 = 120 deg)
    mount_xyz : sonar phase centre in base_link (FLU, m)
    mount_rpy_deg : sonar_link orientation in base_link (roll, pitch, yaw, deg; ROS pitch
        positive = nose down, so a plane sonar looking 15 deg down has pitch 15)
    ping_rate : pings per second (Hz)
    ping_phase : first ping time (s); offsets the pings from the INS clock
    range_cv : range noise coefficient of variation (sigma = range_cv * range)
    noise : "gaussian" or "laplace" (same variance)
    outlier_fraction : probability that a beam's range is a gross outlier (uniform between
        0.3 and 1.3 times the true range); multiplied by the weak-beam noise gain
    dropout : base probability of no detection on a beam
    weak_first_beam : index (0-based, scan order) of the first weak beam; Sarma 2007's
        beams numbered above 35 have a lower SNR
    weak_noise_gain : noise multiplier reached at the last beam (linear ramp from 1)
    weak_dropout : dropout probability reached at the last beam (linear ramp from dropout)
    far_dropout : extra dropout probability at max_range (linear from half of max_range)
    min_range, max_range : detection limits (m); beyond max_range: NaN
    range_scale : every measured range is this times the true one (a sound-speed error:
        assumed / true sound speed; 1.01 = the sonar assumes 1 % too fast)
    """

    geometry: str = "cone"
    n_beams: int = 48
    depression_deg: float = 15.0
    spacing_deg: float = 2.5
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ping_rate: float = 2.0
    ping_phase: float = 0.037
    range_cv: float = 0.05
    noise: str = "gaussian"
    outlier_fraction: float = 0.01
    dropout: float = 0.005
    weak_first_beam: int = 35
    weak_noise_gain: float = 1.6
    weak_dropout: float = 0.15
    far_dropout: float = 0.1
    min_range: float = 0.5
    max_range: float = 200.0
    range_scale: float = 1.0
    beam_vectors: tuple[float, ...] = ()
    points: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.range_scale) and 0.5 < self.range_scale < 2.0):
            raise ValueError(f"SonarModel.range_scale must be in (0.5, 2), got "
                             f"{self.range_scale!r}")
        if self.geometry not in ("cone", "plane", "vectors"):
            raise ValueError(f"SonarModel.geometry must be 'cone', 'plane' or 'vectors', got "
                             f"{self.geometry!r}")
        if self.geometry == "vectors":
            v = np.asarray(self.beam_vectors, dtype=float).reshape(-1)
            if v.size == 0 or v.size % 3 or not np.all(np.isfinite(v)):
                raise ValueError("SonarModel.beam_vectors must be finite numbers, 3 per beam, "
                                 f"got {len(self.beam_vectors)} values")
            b = v.reshape(-1, 3)
            n = np.linalg.norm(b, axis=1)
            if np.any(n < 1e-9):
                raise ValueError("SonarModel.beam_vectors has a zero vector")
            object.__setattr__(self, "beam_vectors",
                               tuple(float(a) for a in (b / n[:, None]).ravel()))
            object.__setattr__(self, "n_beams", b.shape[0])
        if self.noise not in ("gaussian", "laplace"):
            raise ValueError(f"SonarModel.noise must be 'gaussian' or 'laplace', got "
                             f"{self.noise!r}")
        if isinstance(self.n_beams, bool) or int(self.n_beams) != self.n_beams or self.n_beams < 1:
            raise ValueError(f"SonarModel.n_beams must be a positive integer, got "
                             f"{self.n_beams!r}")
        for name in ("spacing_deg", "ping_rate", "max_range", "min_range"):
            _pos(f"SonarModel.{name}", getattr(self, name))
        for name in ("range_cv", "weak_noise_gain", "ping_phase"):
            _pos(f"SonarModel.{name}", getattr(self, name), allow_zero=True)
        for name in ("outlier_fraction", "dropout", "weak_dropout", "far_dropout"):
            _frac(f"SonarModel.{name}", getattr(self, name))
        if not -90 < float(self.depression_deg) < 90:
            raise ValueError(f"SonarModel.depression_deg must be in (-90, 90), got "
                             f"{self.depression_deg!r}")
        if self.min_range >= self.max_range:
            raise ValueError("SonarModel.min_range must be below max_range")
        object.__setattr__(self, "mount_xyz", _vec("SonarModel.mount_xyz", self.mount_xyz))
        object.__setattr__(self, "mount_rpy_deg",
                           _vec("SonarModel.mount_rpy_deg", self.mount_rpy_deg))

    @property
    def angle_min(self) -> float:
        """LaserScan angle of the first beam (rad, counter-clockwise: negative = starboard)."""
        return -0.5 * (self.n_beams - 1) * math.radians(self.spacing_deg)

    @property
    def angle_increment(self) -> float:
        """LaserScan angle increment (rad)."""
        return math.radians(self.spacing_deg)

    @property
    def scan_angles(self) -> np.ndarray:
        """(B,) LaserScan angles (rad, counter-clockwise) in scan order."""
        return frames.scan_azimuths(self.angle_min, self.angle_increment, self.n_beams)

    def beams_sensor(self) -> np.ndarray:
        """(B, 3) unit beam vectors in sonar_link (FLU), scan order."""
        if self.geometry == "vectors":
            return np.asarray(self.beam_vectors, dtype=float).reshape(-1, 3)
        th = self.scan_angles
        if self.geometry == "cone":
            return frames.cone_beams(-math.radians(self.depression_deg), -th)
        return frames.plane_beams(th)

    def mount_rotation(self) -> np.ndarray:
        """(3, 3) sonar_link -> base_link rotation."""
        return frames.rotation_rpy_deg(self.mount_rpy_deg)

    def beam_profile(self) -> tuple[np.ndarray, np.ndarray]:
        """(noise gain (B,), dropout probability (B,)) per beam, before the range term."""
        i = np.arange(self.n_beams)
        span = max(self.n_beams - self.weak_first_beam, 1)
        ramp = np.clip((i - self.weak_first_beam + 1) / span, 0.0, 1.0)
        gain = 1.0 + (self.weak_noise_gain - 1.0) * ramp
        drop = self.dropout + (self.weak_dropout - self.dropout) * ramp
        return gain, drop

    def noise_free(self) -> "SonarModel":
        """A copy without noise, outliers or dropouts (ranges = the ray caster's)."""
        return replace(self, range_cv=0.0, outlier_fraction=0.0, dropout=0.0,
                       weak_dropout=0.0, far_dropout=0.0, weak_noise_gain=1.0)


@dataclass(frozen=True)
class DvlModel:
    """DVL altitude: a ray straight down from ``mount_xyz`` (base_link, FLU, m).

    Attributes
    ----------
    clock : "own" (samples at ``rate`` from ``phase``, independent of the sonar) or "ping"
        (one sample at every ping's stamp plus ``ping_offset``, as a DVL triggered by the
        multibeam or a driver that stamps its altitude with the ping's time; ``rate`` and
        ``phase`` are then unused).  When the sample is written (before or after the scan)
        is a transport delay of the event stream: :class:`Delay`
    rate : Hz;  phase : first sample time (s)
    ping_offset : with clock "ping": sample time minus the ping's stamp (s, any sign);
        samples outside the mission are dropped
    sigma : altitude noise 1-sigma (m), Gaussian
    min_range, max_range : m; outside: NaN
    field_of_view : rad, reported in sensor_msgs/Range
    """

    rate: float = 5.0
    phase: float = 0.013
    sigma: float = 0.1
    mount_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    min_range: float = 0.3
    max_range: float = 120.0
    field_of_view: float = math.radians(4.0)
    clock: str = "own"
    ping_offset: float = 0.0

    def __post_init__(self) -> None:
        if self.clock not in ("own", "ping"):
            raise ValueError(f"DvlModel.clock must be 'own' or 'ping', got {self.clock!r}")
        _finite("DvlModel.ping_offset", self.ping_offset)
        _pos("DvlModel.rate", self.rate)
        _pos("DvlModel.phase", self.phase, allow_zero=True)
        _pos("DvlModel.sigma", self.sigma, allow_zero=True)
        _pos("DvlModel.max_range", self.max_range)
        _pos("DvlModel.field_of_view", self.field_of_view)
        _pos("DvlModel.min_range", self.min_range, allow_zero=True)
        object.__setattr__(self, "mount_xyz", _vec("DvlModel.mount_xyz", self.mount_xyz))


@dataclass(frozen=True)
class InsModel:
    """INS / DVL dead reckoning errors and what the INS reports about them.

    Attributes
    ----------
    rate : INS (odometry) rate, Hz; the IMU and ground truth use the same clock
    initial_offset : horizontal initial position error (m); its direction is random (seeded)
        unless ``initial_offset_xy`` is given
    initial_offset_xy : (2,) m or None: the exact initial error in x, y
    initial_sigma : reported initial horizontal 1-sigma per axis (m)
    heading_bias_deg : magnitude of the constant bias of the reported heading (deg); random
        sign.  It rotates the dead-reckoned velocity and the sonar beams alike
    velocity_misalignment_deg : magnitude of the yaw misalignment of the measured (DVL)
        velocity in base_link (deg, random sign): it rotates the dead-reckoned velocity only,
        so it drifts the INS without biasing the beams (a navigation-grade INS heading is
        good to ~0.05 deg; most DVL/INS drift comes from the DVL's scale and alignment)
    velocity_scale : magnitude of the velocity scale error (fraction); random sign
    heading_bias_rw : heading bias random walk (rad / sqrt(s))
    velocity_scale_rw : scale error random walk (1 / sqrt(s))
    velocity_noise : white noise on each body velocity sample (m/s, 1-sigma)
    attitude_noise_deg : white noise on reported roll and pitch (deg, 1-sigma)
    heading_noise_deg : white noise on reported heading (deg, 1-sigma)
    depth_sigma : depth sensor 1-sigma (m): the INS pose z is the pressure depth (relative to
        the sea surface, :class:`SeaSurface`) with this noise, and its reported z variance
        is ``depth_sigma ** 2``
    drift_fraction : reported horizontal sigma growth per metre travelled (1 % of distance)
    angular_rate_noise : gyro white noise (rad/s), IMU only
    accel_noise : accelerometer white noise (m/s^2), IMU only
    twist_heave : True: the reported body velocity is the full 3-D measured velocity (the
        vehicle's climb included).  False: its vertical component in the map frame is zero
        (rotated with the reported attitude, the twist is horizontal), as from an INS whose
        DVL velocity carries no heave while the vehicle follows the terrain; the
        dead-reckoned horizontal position is the same either way
    report_pose_covariance : False: the pose covariance is all zeros (not reported), as many
        INS drivers publish it
    report_twist_covariance : False: the twist covariance is all zeros (not reported)
    """

    rate: float = 10.0
    initial_offset: float = 15.0
    initial_offset_xy: tuple[float, float] | None = None
    initial_sigma: float = 10.0
    heading_bias_deg: float = 0.05
    velocity_misalignment_deg: float = 0.4
    velocity_scale: float = 0.006
    heading_bias_rw: float = 2e-5
    velocity_scale_rw: float = 1e-5
    velocity_noise: float = 0.02
    attitude_noise_deg: float = 0.03
    heading_noise_deg: float = 0.05
    depth_sigma: float = 0.05
    drift_fraction: float = 0.01
    angular_rate_noise: float = 1e-4
    accel_noise: float = 0.01
    twist_heave: bool = True
    report_pose_covariance: bool = True
    report_twist_covariance: bool = True

    def __post_init__(self) -> None:
        for name in ("twist_heave", "report_pose_covariance", "report_twist_covariance"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"InsModel.{name} must be True or False, got "
                                 f"{getattr(self, name)!r}")
        _pos("InsModel.rate", self.rate)
        _pos("InsModel.initial_sigma", self.initial_sigma)
        _pos("InsModel.depth_sigma", self.depth_sigma)
        for name in ("initial_offset", "heading_bias_deg", "velocity_misalignment_deg",
                     "velocity_scale", "heading_bias_rw",
                     "velocity_scale_rw", "velocity_noise", "attitude_noise_deg",
                     "heading_noise_deg", "drift_fraction", "angular_rate_noise",
                     "accel_noise"):
            _pos(f"InsModel.{name}", getattr(self, name), allow_zero=True)
        if self.velocity_scale >= 0.5:
            raise ValueError("InsModel.velocity_scale must be below 0.5")
        if self.initial_offset_xy is not None:
            object.__setattr__(self, "initial_offset_xy",
                               _vec("InsModel.initial_offset_xy", self.initial_offset_xy, 2))

    def perfect(self) -> "InsModel":
        """A copy whose dead reckoning is exact (no offset, bias, scale or noise)."""
        return replace(self, initial_offset=0.0, initial_offset_xy=None, heading_bias_deg=0.0,
                       velocity_misalignment_deg=0.0, velocity_scale=0.0, heading_bias_rw=0.0,
                       velocity_scale_rw=0.0, velocity_noise=0.0, attitude_noise_deg=0.0,
                       heading_noise_deg=0.0)


@dataclass(frozen=True)
class SeaSurface:
    """Height of the sea surface above the map's vertical datum (m, up) over the mission.

    The map (and the ground truth) are referred to a chart datum; a pressure depth is
    referred to the moving sea surface.  The INS pose z and the depth sensor's z are
    ``map z - h(t)`` (plus their noise), with

    ``h(t) = datum_offset + tide_amplitude * sin(2 pi t / tide_period + tide_phase)``.

    The default (all zero) is a sea surface at the map datum: depth z = map z.

    Attributes
    ----------
    datum_offset : m, mean sea level above the map datum (any sign; a chart datum at the
        lowest astronomical tide lies a metre or more below mean sea level)
    tide_amplitude : m, >= 0
    tide_period : s, > 0 (default 44714 s: the M2 lunar semidiurnal tide, 12.42 h)
    tide_phase_deg : tide phase at t = 0 (deg; 90 = high water at the start: a mission of
        minutes then sees almost the whole amplitude as a constant offset)
    """

    datum_offset: float = 0.0
    tide_amplitude: float = 0.0
    tide_period: float = 44714.0
    tide_phase_deg: float = 0.0

    def __post_init__(self) -> None:
        _finite("SeaSurface.datum_offset", self.datum_offset)
        _pos("SeaSurface.tide_amplitude", self.tide_amplitude, allow_zero=True)
        _pos("SeaSurface.tide_period", self.tide_period)
        _finite("SeaSurface.tide_phase_deg", self.tide_phase_deg)

    @property
    def is_datum(self) -> bool:
        """True when the sea surface is the map datum at every time (h = 0)."""
        return self.datum_offset == 0.0 and self.tide_amplitude == 0.0

    def height(self, t: Any) -> np.ndarray:
        """h(t) (m, up, same shape as ``t`` in s)."""
        t = np.asarray(t, dtype=float)
        return self.datum_offset + self.tide_amplitude * np.sin(
            2.0 * np.pi * t / self.tide_period + math.radians(self.tide_phase_deg))


# =========================================================================== perturbations
#: Names of the simulated streams, as the perturbations select them (the keys of the bag
#: writer's topic table): ground truth, INS odometry, IMU, depth sensor, DVL altitude, scans.
STREAMS: tuple[str, ...] = ("truth", "ins", "imu", "depth", "dvl", "scan")


def _streams(owner: str, v: Any) -> tuple[str, ...]:
    names = (v,) if isinstance(v, str) else tuple(v) if isinstance(v, (tuple, list)) else ()
    bad = [n for n in names if n not in STREAMS]
    if not names or bad:
        raise ValueError(f"{owner}.streams must name one or more of {', '.join(STREAMS)}; "
                         f"got {v!r}")
    return names


class _Timing:
    """Times of one stream's events while the perturbations apply: true time ``tau`` (what
    the values describe), header stamp, log (arrival) time, kept or not; (N,) arrays, s."""

    def __init__(self, tau: np.ndarray) -> None:
        self.tau = tau
        self.stamp = tau.copy()
        self.log = tau.copy()
        self.keep = np.ones(tau.shape, dtype=bool)


@dataclass(frozen=True)
class Delay:
    """Transport delay: the streams' messages reach the recorder ``seconds`` (plus a uniform
    random ``jitter`` in [0, jitter)) after they were measured; their stamps are unchanged.

    E.g. ``Delay("dvl", 0.15)`` with ``Delay("scan", 0.1)``: each DVL altitude is written
    after the scan of the same instant.  Delays add up.

    Attributes
    ----------
    streams : a name of :data:`STREAMS` or a sequence of them
    seconds : s, >= 0
    jitter : s, >= 0 (seeded by the simulation's seed); a jitter longer than a stream's
        period lets its messages arrive out of order
    """

    streams: Any
    seconds: float
    jitter: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "streams", _streams("Delay", self.streams))
        _pos("Delay.seconds", self.seconds, allow_zero=True)
        _pos("Delay.jitter", self.jitter, allow_zero=True)

    def apply(self, tm: _Timing, rng: np.random.Generator) -> None:
        """Perturb one stream's timing ``tm`` in place (``rng``: the stream's generator)."""
        tm.log = tm.log + self.seconds
        if self.jitter > 0:
            tm.log = tm.log + self.jitter * rng.random(tm.log.shape)


@dataclass(frozen=True)
class Dropout:
    """A drop-out: the streams publish nothing measured in [start, start + duration) (s).

    Attributes
    ----------
    streams : a name of :data:`STREAMS` or a sequence of them (e.g. ``("ins", "imu")``)
    start : s of mission time;  duration : s, > 0
    """

    streams: Any
    start: float
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "streams", _streams("Dropout", self.streams))
        _finite("Dropout.start", self.start)
        _pos("Dropout.duration", self.duration)

    def apply(self, tm: _Timing, rng: np.random.Generator) -> None:
        """Perturb one stream's timing ``tm`` in place (``rng``: the stream's generator)."""
        tm.keep &= ~((tm.tau >= self.start) & (tm.tau < self.start + self.duration))


@dataclass(frozen=True)
class StampShift:
    """Stamps off the true time: every message of the streams measured at or after ``start``
    is stamped ``shift`` s later than it was measured; log times are unchanged.

    Over every stream (the default) from some ``start``, a vehicle clock step; on one stream
    from the start, a driver that stamps messages when it receives them (with a
    :class:`Delay` of the same length: the data then lag their stamps by it).  The ground
    truth is shifted with the streams it names, so that it stays the truth at each stamp
    when ``streams`` includes "truth".

    Attributes
    ----------
    shift : s, any sign
    start : s of mission time (default 0: from the start)
    streams : names of :data:`STREAMS` (default all)
    """

    shift: float
    start: float = 0.0
    streams: Any = STREAMS

    def __post_init__(self) -> None:
        _finite("StampShift.shift", self.shift)
        _finite("StampShift.start", self.start)
        object.__setattr__(self, "streams", _streams("StampShift", self.streams))

    def apply(self, tm: _Timing, rng: np.random.Generator) -> None:
        """Perturb one stream's timing ``tm`` in place (``rng``: the stream's generator)."""
        tm.stamp = np.where(tm.tau >= self.start, tm.stamp + self.shift, tm.stamp)


@dataclass(frozen=True)
class OutOfOrder:
    """Occasional reordering on one topic: message ``first``, ``first + every``, ... of each
    of the streams (counted among those kept, in arrival order) arrives ``lag`` s after its
    successor, so that its stamp is older than the one received before it.

    Attributes
    ----------
    streams : a name of :data:`STREAMS` or a sequence of them
    every : int >= 2;  first : int >= 0 (default ``every - 1``)
    lag : s after the successor's arrival, > 0 (1 ms)
    """

    streams: Any
    every: int
    first: int | None = None
    lag: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "streams", _streams("OutOfOrder", self.streams))
        for name, lo in (("every", 2), ("first", 0)):
            v = getattr(self, name)
            if name == "first" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"OutOfOrder.{name} must be an integer >= {lo}, got {v!r}")
        if self.first is None:
            object.__setattr__(self, "first", int(self.every) - 1)
        _pos("OutOfOrder.lag", self.lag)

    def apply(self, tm: _Timing, rng: np.random.Generator) -> None:
        """Perturb one stream's timing ``tm`` in place (``rng``: the stream's generator)."""
        kept = np.flatnonzero(tm.keep)
        order = kept[np.argsort(tm.log[kept], kind="stable")]
        log = tm.log.copy()
        for j in range(int(self.first), order.size - 1, int(self.every)):
            log[order[j]] = tm.log[order[j + 1]] + self.lag
        tm.log = log


#: The perturbation types (:attr:`SimConfig.perturbations`).
Perturbation = Union[Delay, Dropout, StampShift, OutOfOrder]
_PERTURBATIONS = (Delay, Dropout, StampShift, OutOfOrder)


@dataclass(frozen=True)
class SimConfig:
    """A simulated mission.

    Attributes
    ----------
    path : the horizontal track (:class:`Path`)
    duration : seconds to simulate; None = the whole path at ``speed``
    speed : horizontal speed over ground (m/s)
    altitude : height above the (smoothed) seafloor (m), used when ``depth`` is None
    depth : constant depth below the map datum (m, positive down), or None
    terrain_smoothing : Gaussian smoothing (1-sigma, m along track) of the seafloor that the
        altitude controller follows
    min_clearance : never closer than this to the seafloor below (m)
    min_depth : in altitude mode, never shallower than this below the map datum (m): over
        shallow seafloor the altitude is reduced (the demo map is 10-45 m deep, so 20 m of
        altitude is held only where the water is deeper than 22 m)
    attitude_noise_deg : RMS of the true roll / pitch / crab oscillations (deg)
    sonar, dvl, ins : sensor models
    truth_rate : ground-truth rate (Hz); None = the INS rate
    depth_rate : depth-sensor rate (Hz); 0 = no depth events
    epoch_ns : absolute time of t = 0 (ns since the Unix epoch) for bags and nodes
    sea_surface : :class:`SeaSurface`, what the INS and depth z are relative to (default:
        the map datum)
    perturbations : sequence of :class:`Delay`, :class:`Dropout`, :class:`StampShift`,
        :class:`OutOfOrder`, applied in order to the streams each names (see
        :meth:`Simulation.arrivals`); default none: every message arrives at its stamp
    truth_resolution : None, or the node spacing (m, finer than the map's) of the seafloor
        the ranges come from (:func:`finer_truth`): the map plus sub-grid relief
    truth_relief_rms : RMS of that sub-grid relief (m): a float, or (ny, nx) on the map's
        nodes (interpolated bilinearly), e.g. a per-cell uncertainty of the map
    truth_relief_hurst : its Hurst exponent H: power spectral density ``~ f^-(2H + 2)``
        between the map's Nyquist wavelength (twice its spacing) and the truth grid's, none
        at longer wavelengths (the map holds those; :func:`subgrid_relief`)
    """

    path: Path
    duration: float | None = None
    speed: float = 1.5
    altitude: float = 20.0
    depth: float | None = None
    terrain_smoothing: float = 15.0
    min_clearance: float = 5.0
    min_depth: float = 2.0
    attitude_noise_deg: float = 0.5
    sonar: SonarModel = field(default_factory=SonarModel)
    dvl: DvlModel = field(default_factory=DvlModel)
    ins: InsModel = field(default_factory=InsModel)
    truth_rate: float | None = None
    depth_rate: float = 1.0
    epoch_ns: int = 1_700_000_000 * 10**9
    sea_surface: SeaSurface = field(default_factory=SeaSurface)
    perturbations: tuple[Perturbation, ...] = ()
    truth_resolution: float | None = None
    truth_relief_rms: Any = 0.2
    truth_relief_hurst: float = 0.8

    def __post_init__(self) -> None:
        if self.truth_resolution is not None:
            _pos("SimConfig.truth_resolution", self.truth_resolution)
        rms = np.asarray(self.truth_relief_rms, dtype=float)
        if rms.ndim not in (0, 2) or not np.all(np.isfinite(rms) & (rms >= 0)):
            raise ValueError("SimConfig.truth_relief_rms must be a finite float >= 0 or a "
                             "(ny, nx) array of them on the map's nodes")
        if not 0.0 < self.truth_relief_hurst <= 1.0:
            raise ValueError(f"SimConfig.truth_relief_hurst must be in (0, 1], got "
                             f"{self.truth_relief_hurst!r}")
        if not isinstance(self.sea_surface, SeaSurface):
            raise ValueError(f"SimConfig.sea_surface must be a SeaSurface, got "
                             f"{type(self.sea_surface).__name__}")
        if not isinstance(self.perturbations, (tuple, list)):
            raise ValueError(f"SimConfig.perturbations must be a sequence, got "
                             f"{type(self.perturbations).__name__}")
        bad = [p for p in self.perturbations if not isinstance(p, _PERTURBATIONS)]
        if bad:
            raise ValueError(f"SimConfig.perturbations must hold Delay, Dropout, StampShift or "
                             f"OutOfOrder objects, got {bad[0]!r}")
        object.__setattr__(self, "perturbations", tuple(self.perturbations))
        if not isinstance(self.path, Path):
            raise ValueError(f"SimConfig.path must be a Path, got {type(self.path).__name__}")
        _pos("SimConfig.speed", self.speed)
        if self.duration is not None:
            _pos("SimConfig.duration", self.duration)
            if self.duration * self.speed > self.path.length + 1e-6:
                raise ValueError(
                    f"SimConfig.duration {self.duration:g} s at {self.speed:g} m/s needs "
                    f"{self.duration * self.speed:.0f} m of path; the path is "
                    f"{self.path.length:.0f} m (at most {self.path.length / self.speed:.0f} s)")
        _pos("SimConfig.altitude", self.altitude)
        if self.depth is not None:
            _pos("SimConfig.depth", self.depth, allow_zero=True)
        _pos("SimConfig.terrain_smoothing", self.terrain_smoothing, allow_zero=True)
        _pos("SimConfig.min_clearance", self.min_clearance, allow_zero=True)
        _pos("SimConfig.min_depth", self.min_depth, allow_zero=True)
        _pos("SimConfig.attitude_noise_deg", self.attitude_noise_deg, allow_zero=True)
        if self.truth_rate is not None:
            _pos("SimConfig.truth_rate", self.truth_rate)
        _pos("SimConfig.depth_rate", self.depth_rate, allow_zero=True)
        if isinstance(self.epoch_ns, bool) or int(self.epoch_ns) != self.epoch_ns \
                or self.epoch_ns < 0:
            raise ValueError(f"SimConfig.epoch_ns must be a non-negative integer, got "
                             f"{self.epoch_ns!r}")

    @property
    def mission_time(self) -> float:
        """Simulated duration (s)."""
        return self.duration if self.duration is not None else self.path.length / self.speed


# =========================================================================== events
class InsOdom(NamedTuple):
    """INS dead reckoning (nav_msgs/Odometry on /ins/odom: pose in map, twist in base_link).

    Attributes
    ----------
    t : s since mission start (the stamp)
    position : (3,) m, map frame horizontally (dead reckoned); z = minus the pressure depth
        below the sea surface (the map z when the surface is at the map datum)
    orientation : (4,) quaternion (x, y, z, w), base_link -> true-north ENU, heading biased
    velocity : (3,) m/s, measured body velocity (base_link, FLU); horizontal in the map
        frame (no heave) when ``InsModel.twist_heave`` is False
    angular_velocity : (3,) rad/s, base_link
    pose_covariance : (6, 6) (x, y, z, rot x, rot y, rot z), m^2 and rad^2; zeros when not
        reported
    twist_covariance : (6, 6) (vx, vy, vz, wx, wy, wz); zeros when not reported
    """

    t: float
    position: np.ndarray
    orientation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray


class ImuSample(NamedTuple):
    """IMU (sensor_msgs/Imu on /ins/imu), base_link.

    Attributes
    ----------
    t : s
    orientation : (4,) quaternion, base_link -> true-north ENU (the INS attitude)
    angular_velocity : (3,) rad/s;  linear_acceleration : (3,) m/s^2, specific force
        (gravity included: +9.81 on z when level)
    orientation_covariance, angular_velocity_covariance, linear_acceleration_covariance :
        (3, 3)
    """

    t: float
    orientation: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    orientation_covariance: np.ndarray
    angular_velocity_covariance: np.ndarray
    linear_acceleration_covariance: np.ndarray


class DvlAltitude(NamedTuple):
    """DVL altitude (sensor_msgs/Range on /dvl/altitude, frame dvl_link).

    Attributes
    ----------
    t : s;  altitude : m (NaN = no bottom lock);  sigma : m
    min_range, max_range, field_of_view : as in sensor_msgs/Range (m, m, rad)
    """

    t: float
    altitude: float
    sigma: float
    min_range: float
    max_range: float
    field_of_view: float


class DepthSample(NamedTuple):
    """Depth sensor: the vehicle's z (m, up) below the sea surface (:class:`SeaSurface`; the
    map-frame z when the surface is at the map datum) with its 1-sigma (m)."""

    t: float
    z: float
    sigma: float


class SonarScan(NamedTuple):
    """One multibeam ping (sensor_msgs/LaserScan on /sonar/scan, frame sonar_link).

    Attributes
    ----------
    t : s
    ranges : (B,) m, scan order; NaN = no return
    angle_min, angle_increment : rad (LaserScan: counter-clockwise, azimuth = -angle)
    range_min, range_max : m
    scan_time : s between pings
    intensities : (B,) relative SNR of each beam (1 = nominal, lower on weak beams)
    beams : None, or (B, 3) unit beam vectors in sonar_link when the ping is sent as a
        PointCloud2 of detections (:attr:`SonarModel.points`; :attr:`points`)
    """

    t: float
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    scan_time: float
    intensities: np.ndarray
    beams: np.ndarray | None = None

    @property
    def points(self) -> np.ndarray:
        """(N, 3) detections ``range * beam`` in sonar_link (m), beams with a return only."""
        if self.beams is None:
            raise ValueError("this ping is a LaserScan (SonarModel.points is False)")
        ok = np.isfinite(self.ranges)
        return self.ranges[ok, None] * self.beams[ok]


class GroundTruth(NamedTuple):
    """True vehicle state (nav_msgs/Odometry on /ground_truth/odom).

    Attributes
    ----------
    t : s;  position : (3,) m map frame;  orientation : (4,) base_link -> true-north ENU
    velocity : (3,) m/s base_link;  angular_velocity : (3,) rad/s base_link
    """

    t: float
    position: np.ndarray
    orientation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray


Event = Union[InsOdom, ImuSample, DvlAltitude, DepthSample, SonarScan, GroundTruth]

# order among events with equal stamps: truth first, then INS, IMU, depth, DVL, sonar
_ORDER = {GroundTruth: 0, InsOdom: 1, ImuSample: 2, DepthSample: 3, DvlAltitude: 4,
          SonarScan: 5}


class Arrival(NamedTuple):
    """An event and when it reaches the recorder / subscriber.

    Attributes
    ----------
    log_t : s since mission start (the bag's log time; the event's ``t`` is its header stamp)
    event : Event
    """

    log_t: float
    event: Event


class TruthState(NamedTuple):
    """True state at times ``t`` (N,): positions (N, 3) map; quaternions (N, 4) true ENU;
    grid-frame velocity (N, 3) m/s; body velocity (N, 3); body rates (N, 3); eta (N,) rad."""

    t: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    velocity_map: np.ndarray
    velocity_body: np.ndarray
    angular_velocity: np.ndarray
    eta: np.ndarray


# =========================================================================== simulation
def _sinusoids(rng: np.random.Generator, rms: float, n: int = 4,
               periods: tuple[float, float] = (3.0, 40.0)):
    """Random smooth zero-mean process as a sum of n sinusoids with total RMS ``rms``."""
    w = 2 * np.pi / rng.uniform(*periods, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = rng.uniform(0.5, 1.0, n)
    a *= rms * math.sqrt(2.0 / np.sum(a * a)) if rms > 0 else 0.0

    def f(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.sum(a * np.sin(np.multiply.outer(t, w) + ph), axis=-1)

    return f


def _yaw_quat(angle: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotations by ``angle`` (rad, counter-clockwise) about z."""
    angle = np.asarray(angle, dtype=float)
    return np.stack([np.zeros_like(angle), np.zeros_like(angle), np.sin(angle / 2),
                     np.cos(angle / 2)], axis=-1)


class Simulation:
    """A simulated mission: the truth as functions of time and the sensor event stream.

    Build with :func:`simulate`.  Deterministic given the seed: every random draw comes from
    ``numpy.random.default_rng(seed)`` in a fixed order (a perturbation's, e.g. a delay
    jitter, from a generator of its own seeded by (seed, its index, the stream)).

    Attributes
    ----------
    config : SimConfig
    map : BathymetryMap
    seed : int
    heading_bias : float, rad, initial INS heading bias (INS yaw minus true yaw, CCW)
    velocity_misalignment : float, rad, yaw of the measured velocity in base_link (CCW)
    velocity_scale : float, initial velocity scale error
    initial_offset : (3,) m, initial INS position error
    """

    def __init__(self, bmap: BathymetryMap, config: SimConfig, seed: int = 0) -> None:
        if not isinstance(bmap, BathymetryMap):
            raise ValueError(f"bmap must be a BathymetryMap, got {type(bmap).__name__}")
        if not isinstance(config, SimConfig):
            raise ValueError(f"config must be a SimConfig, got {type(config).__name__}")
        self.config = config
        self.map = bmap
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        self._rng = rng
        T = config.mission_time
        self.duration = T
        self._profile(T)
        deg = math.radians(config.attitude_noise_deg)
        self._roll_noise = _sinusoids(rng, deg)
        self._pitch_noise = _sinusoids(rng, deg)
        self._crab = _sinusoids(rng, deg, periods=(10.0, 60.0))
        ins = config.ins
        sign = rng.choice([-1.0, 1.0], 3)
        self.heading_bias = float(sign[0] * math.radians(ins.heading_bias_deg))
        self.velocity_scale = float(sign[1] * ins.velocity_scale)
        self.velocity_misalignment = float(sign[2] * math.radians(ins.velocity_misalignment_deg))
        if ins.initial_offset_xy is not None:
            off = np.array([*ins.initial_offset_xy, 0.0])
        else:
            a = rng.uniform(0, 2 * np.pi)
            off = ins.initial_offset * np.array([math.cos(a), math.sin(a), 0.0])
        self.initial_offset = off
        self._events: list[Arrival] | None = None
        self._seed_streams = rng.integers(0, 2**63 - 1, 4)
        #: the seafloor the ranges come from: the map, or a finer one (SimConfig)
        self.truth_map = bmap
        if config.truth_resolution is not None:
            self.truth_map = finer_truth(
                bmap, config.truth_resolution, config.truth_relief_rms,
                config.truth_relief_hurst, self._truth_bounds(),
                np.random.default_rng([self.seed, _TRUTH_SEED]))

    def _truth_bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) (m) the beams can reach: the track's box grown by the
        sonar's maximum range (and a margin), within the map."""
        cfg = self.config
        ps = cfg.path.sample(np.linspace(0.0, self.duration * cfg.speed, 512))
        reach = cfg.sonar.max_range + 10.0 + float(np.linalg.norm(cfg.sonar.mount_xyz))
        b = self.map.bounds
        return (max(b[0], float(ps.x.min()) - reach), max(b[1], float(ps.y.min()) - reach),
                min(b[2], float(ps.x.max()) + reach), min(b[3], float(ps.y.max()) + reach))

    # ------------------------------------------------------------------ vertical profile
    def _profile(self, T: float) -> None:
        cfg = self.config
        length = T * cfg.speed
        ds = 1.0
        s = np.arange(-50.0, length + 50.0 + ds, ds)
        ps = cfg.path.sample(s)
        inside = s >= 0
        inside &= s <= length
        on_map = self.map.contains(ps.x, ps.y)
        if not np.all(on_map[inside]):
            k = int(np.flatnonzero(inside & ~on_map)[0])
            raise MapError(f"the track leaves the map (or crosses missing data) at "
                           f"({ps.x[k]:.1f}, {ps.y[k]:.1f}), {s[k]:.0f} m along the path; "
                           f"map {self.map.source} covers x {self.map.bounds[0]:.0f}.."
                           f"{self.map.bounds[2]:.0f}, y {self.map.bounds[1]:.0f}.."
                           f"{self.map.bounds[3]:.0f}")
        floor = self.map.elevation(ps.x, ps.y)
        good = np.isfinite(floor)
        floor = np.interp(s, s[good], floor[good])
        if cfg.depth is not None:
            z = np.full_like(s, -float(cfg.depth))
            clearance = z - floor
            if np.any(clearance[inside] < cfg.min_clearance):
                k = int(np.flatnonzero(inside & (clearance < cfg.min_clearance))[0])
                raise ValueError(f"at depth {cfg.depth:g} m the vehicle is within "
                                 f"{cfg.min_clearance:g} m of the seafloor at "
                                 f"({ps.x[k]:.1f}, {ps.y[k]:.1f}) (seafloor {floor[k]:.1f} m)")
        else:
            sm = (gaussian_filter1d(floor, cfg.terrain_smoothing / ds, mode="nearest")
                  if cfg.terrain_smoothing > 0 else floor)
            z = np.minimum(sm + cfg.altitude, -cfg.min_depth)
            if cfg.terrain_smoothing > 0:
                z = gaussian_filter1d(z, 2.0 / ds, mode="nearest")
            z = np.maximum(z, floor + cfg.min_clearance)
        self._s_grid = s
        self._z_grid = z
        self._dz_grid = np.gradient(z, ds)

    # ------------------------------------------------------------------ truth
    def truth(self, t: Any) -> TruthState:
        """True state at times ``t`` (s, 1-D)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        cfg = self.config
        s = cfg.speed * t
        ps = cfg.path.sample(s)
        z = np.interp(s, self._s_grid, self._z_grid)
        dzds = np.interp(s, self._s_grid, self._dz_grid)
        pos = np.column_stack([ps.x, ps.y, z])
        eta = self._eta(ps.x, ps.y)
        v_map = np.column_stack([cfg.speed * np.sin(ps.bearing), cfg.speed * np.cos(ps.bearing),
                                 cfg.speed * dzds])
        q = self._attitude(t, ps, dzds, eta)
        R = frames.quat_to_matrix(q)                      # body -> true ENU
        v_true_enu = np.einsum("nji,nj->ni", frames.true_to_grid_matrix(eta), v_map)
        v_body = np.einsum("nji,nj->ni", R, v_true_enu)
        h = 0.05
        qm = self._attitude(t - h, cfg.path.sample(s - cfg.speed * h),
                            np.interp(s - cfg.speed * h, self._s_grid, self._dz_grid), eta)
        qp = self._attitude(t + h, cfg.path.sample(s + cfg.speed * h),
                            np.interp(s + cfg.speed * h, self._s_grid, self._dz_grid), eta)
        dq = frames.quat_multiply(qm * np.array([-1, -1, -1, 1.0]), qp)  # qm^-1 qp, body
        dq *= np.sign(dq[:, 3:4] + 1e-300)
        omega = 2.0 * dq[:, :3] / (2 * h)
        return TruthState(t, pos, q, v_map, v_body, omega, eta)

    def _eta(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        if self.map.crs is None:
            return np.zeros_like(x)
        eta = np.asarray(frames.grid_convergence(self.map.crs, x, y), dtype=float)
        return np.where(np.isfinite(eta), eta, 0.0).reshape(np.shape(x))

    def _attitude(self, t, ps: PathSample, dzds, eta) -> np.ndarray:
        cfg = self.config
        heading = ps.bearing - eta + self._crab(t)             # true heading, clockwise
        pitch = np.arctan(dzds) + self._pitch_noise(t)         # nose up +
        roll = np.arctan(cfg.speed ** 2 * ps.curvature / GRAVITY) + self._roll_noise(t)
        return frames.quat_from_hpr(heading, pitch, roll)

    # ------------------------------------------------------------------ streams
    def _times(self, rate: float, phase: float = 0.0) -> np.ndarray:
        n = int(math.floor((self.duration - phase) * rate + 1e-9)) + 1
        return phase + np.arange(max(n, 0)) / rate

    def _ins_stream(self, rng: np.random.Generator) -> tuple[list[InsOdom], list[ImuSample]]:
        cfg, ins = self.config, self.config.ins
        t = self._times(ins.rate)
        tr = self.truth(t)
        n = len(t)
        dt = 1.0 / ins.rate
        b = self.heading_bias + np.concatenate(
            [[0.0], np.cumsum(rng.normal(0, ins.heading_bias_rw * math.sqrt(dt), n - 1))])
        sc = self.velocity_scale + np.concatenate(
            [[0.0], np.cumsum(rng.normal(0, ins.velocity_scale_rw * math.sqrt(dt), n - 1))])
        cm, sm = math.cos(self.velocity_misalignment), math.sin(self.velocity_misalignment)
        vb = tr.velocity_body
        v_rot = np.column_stack([cm * vb[:, 0] - sm * vb[:, 1], sm * vb[:, 0] + cm * vb[:, 1],
                                 vb[:, 2]])
        v_meas = (1.0 + sc)[:, None] * v_rot + rng.normal(0, ins.velocity_noise, (n, 3))
        att_err = np.radians(ins.attitude_noise_deg) * rng.standard_normal((n, 2))
        yaw_err = b + math.radians(ins.heading_noise_deg) * rng.standard_normal(n)
        q_err = frames.quat_from_rpy(att_err[:, 0], att_err[:, 1], yaw_err)  # world frame
        q_ins = frames.quat_multiply(q_err, tr.orientation)
        # dead reckoning in the map frame: grid velocity = T(eta) R(q_ins) v_meas
        Rg = np.einsum("nij,njk->nik", frames.true_to_grid_matrix(tr.eta),
                       frames.quat_to_matrix(q_ins))
        u = np.einsum("nij,nj->ni", Rg, v_meas)
        pos = np.empty((n, 3))
        pos[0, :2] = tr.position[0, :2] + self.initial_offset[:2]
        pos[1:, :2] = pos[0, :2] + np.cumsum(u[:-1, :2] * dt, axis=0)
        pos[:, 2] = tr.position[:, 2] + self.initial_offset[2] \
            + rng.normal(0, ins.depth_sigma, n)
        if not cfg.sea_surface.is_datum:      # pressure depth: below the moving surface
            pos[:, 2] -= cfg.sea_surface.height(t)
        if not ins.twist_heave:               # the reported twist: horizontal in the map
            u_flat = np.column_stack([u[:, 0], u[:, 1], np.zeros(n)])
            v_meas = np.einsum("nji,nj->ni", Rg, u_flat)
        dist = cfg.speed * t
        var_h = ins.initial_sigma ** 2 + (ins.drift_fraction * dist) ** 2
        att_var = np.radians(max(ins.attitude_noise_deg, 1e-3)) ** 2
        yaw_var = np.radians(max(ins.heading_bias_deg, ins.heading_noise_deg, 1e-3)) ** 2
        rate_var = max(ins.angular_rate_noise, 1e-6) ** 2
        omega = tr.angular_velocity + rng.normal(0, ins.angular_rate_noise, (n, 3))
        twist_cov = np.diag([max(ins.velocity_noise, 1e-3) ** 2] * 3 + [rate_var] * 3)
        if not ins.report_twist_covariance:
            twist_cov = np.zeros((6, 6))
        # specific force: body-frame (acceleration + gravity), from the grid-frame velocity
        h = 0.05
        a_map = (self.truth(t + h).velocity_map - self.truth(t - h).velocity_map) / (2 * h)
        a_map[:, 2] += GRAVITY
        a_true_enu = np.einsum("nji,nj->ni", frames.true_to_grid_matrix(tr.eta), a_map)
        acc = np.einsum("nji,nj->ni", frames.quat_to_matrix(tr.orientation), a_true_enu)
        acc += rng.normal(0, ins.accel_noise, (n, 3))
        ori_cov = np.diag([att_var, att_var, yaw_var])
        odo, imu = [], []
        for k in range(n):
            pc = np.zeros((6, 6))
            if ins.report_pose_covariance:
                pc[0, 0] = pc[1, 1] = var_h[k]
                pc[2, 2] = ins.depth_sigma ** 2
                pc[3:, 3:] = ori_cov
            odo.append(InsOdom(float(t[k]), pos[k], q_ins[k], v_meas[k], omega[k], pc,
                               twist_cov))
            imu.append(ImuSample(float(t[k]), q_ins[k], omega[k], acc[k], ori_cov,
                                 np.eye(3) * rate_var,
                                 np.eye(3) * max(ins.accel_noise, 1e-4) ** 2))
        self._ins_truth = (t, tr)
        return odo, imu

    def _rays(self, t: np.ndarray, beams: np.ndarray, mount_xyz, mount_R) -> tuple:
        """Origins and directions (N * B, 3) of beams at times t from the true poses."""
        tr = self.truth(t)
        Rg = np.einsum("nij,njk->nik", frames.true_to_grid_matrix(tr.eta),
                       frames.quat_to_matrix(tr.orientation))      # body -> grid
        dirs = np.einsum("nij,bj->nbi", Rg @ mount_R, beams)
        dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
        off = np.einsum("nij,j->ni", Rg, np.asarray(mount_xyz, dtype=float))
        orig = np.broadcast_to((tr.position + off)[:, None, :], dirs.shape)
        B = beams.shape[0]
        return (np.ascontiguousarray(orig.reshape(-1, 3)),
                np.ascontiguousarray(dirs.reshape(-1, 3)), B, tr)

    def exact_ranges(self, t: Any) -> np.ndarray:
        """(N, B) noise-free sonar ranges at times ``t`` (the ray caster's, NaN = no hit or
        beyond max_range): what the scans carry with :meth:`SonarModel.noise_free`."""
        son = self.config.sonar
        t = np.atleast_1d(np.asarray(t, dtype=float))
        o, d, B, _ = self._rays(t, son.beams_sensor(), son.mount_xyz, son.mount_rotation())
        r = self.truth_map.raycast(o, d, max_range=son.max_range).t
        return r.reshape(len(t), B)

    def exact_altitudes(self, t: Any) -> np.ndarray:
        """(N,) noise-free DVL altitudes at times ``t`` (NaN = no hit)."""
        dvl = self.config.dvl
        t = np.atleast_1d(np.asarray(t, dtype=float))
        o, d, _, _ = self._rays(t, np.array([[0.0, 0.0, -1.0]]), dvl.mount_xyz, np.eye(3))
        # a DVL's ray is straight down in the world, whatever the attitude
        d = np.tile([0.0, 0.0, -1.0], (len(t), 1))
        return self.truth_map.raycast(o, d, max_range=dvl.max_range).t

    def _sonar_stream(self, rng: np.random.Generator) -> list[SonarScan]:
        son = self.config.sonar
        t = self._times(son.ping_rate, son.ping_phase)
        if len(t) == 0:
            return []
        exact = self.exact_ranges(t)
        n, B = exact.shape
        gain, drop = son.beam_profile()
        sigma = son.range_cv * exact * gain[None, :]
        if son.noise == "laplace":
            noise = rng.laplace(0.0, 1.0 / math.sqrt(2.0), (n, B))
        else:
            noise = rng.standard_normal((n, B))
        r = exact + np.nan_to_num(sigma) * noise
        p_out = np.clip(son.outlier_fraction * gain, 0, 1)
        out = rng.random((n, B)) < p_out[None, :]
        r = np.where(out, exact * rng.uniform(0.3, 1.3, (n, B)), r)
        far = np.clip((exact - 0.5 * son.max_range) / (0.5 * son.max_range), 0, 1)
        p_drop = np.clip(drop[None, :] + son.far_dropout * np.nan_to_num(far), 0, 1)
        dropped = rng.random((n, B)) < p_drop
        r = np.where(dropped, np.nan, r)
        if son.range_scale != 1.0:
            r = r * son.range_scale
        r = np.maximum(r, son.min_range)
        r = np.where(np.isfinite(exact) & (r <= son.max_range), r, np.nan)
        intens = (1.0 / gain).astype(np.float32)
        beams = son.beams_sensor() if son.points else None
        return [SonarScan(float(t[k]), r[k], son.angle_min, son.angle_increment,
                          son.min_range, son.max_range, 1.0 / son.ping_rate, intens, beams)
                for k in range(n)]

    def _dvl_stream(self, rng: np.random.Generator) -> list[DvlAltitude]:
        dvl, son = self.config.dvl, self.config.sonar
        if dvl.clock == "ping":
            t = self._times(son.ping_rate, son.ping_phase) + dvl.ping_offset
            t = t[(t >= 0) & (t <= self.duration)]
        else:
            t = self._times(dvl.rate, dvl.phase)
        if len(t) == 0:
            return []
        alt = self.exact_altitudes(t) + rng.normal(0, dvl.sigma, len(t))
        alt = np.where((alt >= dvl.min_range) & (alt <= dvl.max_range), alt, np.nan)
        return [DvlAltitude(float(tk), float(a), dvl.sigma, dvl.min_range, dvl.max_range,
                            dvl.field_of_view) for tk, a in zip(t, alt)]

    def _depth_stream(self, rng: np.random.Generator) -> list[DepthSample]:
        cfg = self.config
        if cfg.depth_rate <= 0:
            return []
        t = self._times(cfg.depth_rate, 0.021)
        z = self.truth(t).position[:, 2] + rng.normal(0, cfg.ins.depth_sigma, len(t))
        if not cfg.sea_surface.is_datum:
            z -= cfg.sea_surface.height(t)
        return [DepthSample(float(tk), float(zk), cfg.ins.depth_sigma) for tk, zk in zip(t, z)]

    def _truth_stream(self) -> list[GroundTruth]:
        rate = self.config.truth_rate or self.config.ins.rate
        t = self._times(rate)
        tr = self.truth(t)
        return [GroundTruth(float(t[k]), tr.position[k], tr.orientation[k],
                            tr.velocity_body[k], tr.angular_velocity[k]) for k in range(len(t))]

    def _build(self) -> list[Arrival]:
        # independent generators per stream: changing one sensor leaves the others alone
        rngs = [np.random.default_rng(int(s)) for s in self._seed_streams]
        odo, imu = self._ins_stream(rngs[0])
        streams: dict[str, list[Event]] = {
            "truth": self._truth_stream(), "ins": odo, "imu": imu,
            "depth": self._depth_stream(rngs[3]), "dvl": self._dvl_stream(rngs[2]),
            "scan": self._sonar_stream(rngs[1])}
        out: list[Arrival] = []
        for name, evs in streams.items():
            out += self._perturb(name, evs)
        out.sort(key=lambda a: (a.log_t, _ORDER[type(a.event)]))
        return out

    def _perturb(self, name: str, events: list[Event]) -> list[Arrival]:
        """One stream's arrivals after the perturbations that name it (in their order)."""
        mine = [(i, p) for i, p in enumerate(self.config.perturbations) if name in p.streams]
        if not mine or not events:
            return [Arrival(e.t, e) for e in events]
        tm = _Timing(np.array([e.t for e in events], dtype=float))
        for i, p in mine:
            # a generator per (perturbation, stream), apart from the sensors' draws
            p.apply(tm, np.random.default_rng([self.seed, i, STREAMS.index(name)]))
        out = []
        for k in np.flatnonzero(tm.keep):
            e = events[k]
            if tm.stamp[k] != e.t:
                e = e._replace(t=float(tm.stamp[k]))
            out.append(Arrival(float(tm.log[k]), e))
        return out

    def arrivals(self) -> Iterator[Arrival]:
        """Every message with its arrival (log) time, in arrival order (computed once).

        Each event is measured at its true time (the values describe the vehicle then); the
        perturbations of :attr:`SimConfig.perturbations` drop events (:class:`Dropout`),
        shift stamps (:class:`StampShift`: the event's ``t``) and delay or reorder arrivals
        (:class:`Delay`, :class:`OutOfOrder`).  Without perturbations ``log_t == event.t``
        and the order is by stamp (ties: truth, INS, IMU, depth, DVL, sonar).
        """
        if self._events is None:
            self._events = self._build()
        return iter(self._events)

    def events(self) -> Iterator[Event]:
        """The events in arrival order (:meth:`arrivals`; by stamp without perturbations)."""
        return (a.event for a in self.arrivals())

    def __len__(self) -> int:
        if self._events is None:
            self._events = self._build()
        return len(self._events)

    def counts(self) -> dict[str, int]:
        """Number of events of each type (by class name)."""
        out: dict[str, int] = {}
        for e in self.events():
            out[type(e).__name__] = out.get(type(e).__name__, 0) + 1
        return out

    def __repr__(self) -> str:
        return (f"Simulation({self.duration:.1f} s, {self.config.path!r}, seed={self.seed}, "
                f"map={self.map.source})")


#: the finer truth's relief draws from default_rng([seed, _TRUTH_SEED]): the other streams
#: are those of the same seed without it
_TRUTH_SEED = 20


def subgrid_relief(rng: np.random.Generator, shape: tuple[int, int], spacing: float,
                   map_spacing: float, rms: float, hurst: float) -> np.ndarray:
    """(ny, nx) zero-mean relief (m) of RMS ``rms`` on a grid of ``spacing`` (m) that a map
    of ``map_spacing`` (m) cannot hold.

    Gaussian, isotropic, power spectral density ``~ f^-(2 hurst + 2)`` (f the radial
    frequency, cycles/m: a fractal surface of dimension 3 - hurst, as
    :func:`bathy_fix.core.terrain.rough` below its corner) above the map's Nyquist
    frequency ``1 / (2 map_spacing)``, tapered in from zero there over half an octave
    (cosine); none at longer wavelengths, which the map's nodes resolve.
    Synthesised by FFT on a grid padded by 16 map cells, then cropped (no wrap-around).
    """
    ny, nx = shape
    pad = int(math.ceil(16.0 * map_spacing / spacing))
    my, mx = ny + pad, nx + pad
    fy = np.fft.fftfreq(my, d=spacing)[:, None]
    fx = np.fft.rfftfreq(mx, d=spacing)[None, :]
    f = np.hypot(fx, fy)
    f_lo = 0.5 / map_spacing
    with np.errstate(divide="ignore"):
        psd = np.where(f > 0, f, np.inf) ** (-(2.0 * hurst + 2.0))
    taper = np.clip(2.0 * np.log2(f / f_lo, where=f > 0, out=np.full_like(f, -1.0)), 0, 1)
    amp = np.sqrt(psd) * np.sin(0.5 * np.pi * taper) ** 2
    field = np.fft.irfft2(np.fft.rfft2(rng.standard_normal((my, mx))) * amp,
                          s=(my, mx))[:ny, :nx]
    field -= field.mean()
    sd = field.std()
    return field * (rms / sd) if sd > 0 else field


def finer_truth(bmap: BathymetryMap, resolution: float, relief_rms: Any, hurst: float,
                bounds: tuple[float, float, float, float],
                rng: np.random.Generator) -> BathymetryMap:
    """A seafloor finer than ``bmap`` over ``bounds`` (xmin, ymin, xmax, ymax, m): nodes
    every ``resolution`` m (at most the map's spacing), the map's own surface there plus
    :func:`subgrid_relief`; NaN where the map has none.  ``relief_rms`` (m): a float, or
    (ny, nx) on the map's nodes, interpolated bilinearly (unit relief times it).

    The map is then this truth seen at its own resolution: its error is the relief, which
    ``FixConfig.map_sigma`` (or a per-cell uncertainty) is meant to describe.
    """
    dx = max(bmap.spacing)
    if not 0 < resolution <= dx:
        raise ValueError(f"truth resolution must be in (0, {dx:g}] m (the map's spacing), "
                         f"got {resolution!r}")
    x = np.arange(bounds[0], bounds[2] + 1e-9, resolution)
    y = np.arange(bounds[1], bounds[3] + 1e-9, resolution)
    if x.size < 3 or y.size < 3:
        raise ValueError(f"truth bounds {bounds} hold fewer than 3 x 3 nodes at {resolution} m")
    X, Y = np.meshgrid(x, y)
    rms = np.asarray(relief_rms, dtype=float)
    if rms.ndim == 0:
        relief = subgrid_relief(rng, X.shape, resolution, dx, float(rms), hurst)
        what = f"{float(rms):g} m"
    else:
        if rms.shape != bmap.shape:
            raise ValueError(f"relief_rms must be a float or have the map's shape "
                             f"{bmap.shape}, got {rms.shape}")
        from scipy.ndimage import map_coordinates

        s = map_coordinates(rms, [(Y - bmap.y[0]) / (bmap.y[1] - bmap.y[0]),
                                  (X - bmap.x[0]) / (bmap.x[1] - bmap.x[0])], order=1,
                            mode="nearest")
        relief = s * subgrid_relief(rng, X.shape, resolution, dx, 1.0, hurst)
        what = f"{float(np.median(rms)):g} m (median per cell)"
    return BathymetryMap(x, y, bmap.elevation(X, Y) + relief, crs=bmap.crs,
                         source=f"{bmap.source} + {what} sub-grid relief at "
                                f"{resolution:g} m")


def simulate(bmap: BathymetryMap, config: SimConfig, seed: int = 0) -> Simulation:
    """Simulate a mission over ``bmap``: see :class:`Simulation` and the module docstring.

    Raises
    ------
    MapError
        The track leaves the map (or crosses missing data).
    ValueError
        Inconsistent configuration (names the field).
    """
    return Simulation(bmap, config, seed)


# =========================================================================== the demo
def demo_path() -> Path:
    """The demo mission's track on maps/demo_bay.tif (EPSG:32619): 600 m grid-west.

    A straight run along y = 4597600 from the rocky shelf (x = 300570, rough: good fixes from
    the first ping, which pull the EKF in from the INS's 15 m initial error) down the east
    channel wall (sloping: fixes constrained across the slope only; ambiguous along it) onto
    the channel floor (x = 299970: nearly flat, 15 cm roughness under 4 m of range noise: no
    usable horizontal fix, the EKF coasts on its corrected dead reckoning).
    """
    return straight_run((300570.0, 4597600.0), (299970.0, 4597600.0))


def demo_config(duration: float | None = None, **overrides: Any) -> SimConfig:
    """SimConfig of the demo mission (the defaults of every model on :func:`demo_path`)."""
    return SimConfig(path=demo_path(), duration=duration, **overrides)
