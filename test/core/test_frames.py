"""Tests of bathy_fix.core.frames: paper chain vs ROS route, quaternions, convergence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bathy_fix.core import frames as fr

FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
RNG_SEED = 20070929

angle = st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False)
tilt = st.floats(-1.45, 1.45, allow_nan=False, allow_infinity=False)  # away from gimbal lock


def _random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _same_rotation(q1: np.ndarray, q2: np.ndarray, atol: float = 1e-12) -> bool:
    return bool(np.allclose(np.abs(np.sum(q1 * q2, axis=-1)), 1.0, atol=atol))


# ----------------------------------------------------------------- paper rotations


@pytest.mark.parametrize("fn", [fr.rot_alpha, fr.rot_beta, fr.rot_gamma, fr.rot_delta,
                                fr.rot_epsilon, fr.rot_eta])
def test_paper_rotations_orthonormal(fn):
    rng = np.random.default_rng(RNG_SEED)
    a = rng.uniform(-np.pi, np.pi, 50)
    R = fn(a)
    assert R.shape == (50, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    assert fn(0.3).shape == (3, 3)


def test_rot_delta_corrected_form():
    d = 0.4
    c, s = np.cos(d), np.sin(d)
    np.testing.assert_array_equal(fr.rot_delta(d), [[c, 0, -s], [0, 1, 0], [s, 0, c]])
    # Pitch nose up: body x expressed in NED has a negative (upward) down-component.
    nose_ned = fr.rot_delta(d).T @ [1.0, 0.0, 0.0]
    assert nose_ned[2] < 0.0


def test_paper_angle_senses():
    # Heading 90 deg (east): body x in NED is east.
    np.testing.assert_allclose(fr.rot_gamma(np.pi / 2).T @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # Roll starboard down: body y (starboard) in NED has a positive down-component.
    assert (fr.rot_epsilon(0.2).T @ [0, 1, 0])[2] > 0.0
    # Beam: alpha < 0 points down (FRD z > 0), beta > 0 points to starboard (FRD y > 0).
    u = fr.rot_beta(0.3) @ fr.rot_alpha(-0.2) @ [1, 0, 0]
    assert u[2] > 0 and u[1] > 0


def test_true_to_grid_matches_paper_eta():
    for eta in (-0.3, 0.0, 0.0277, 1.0):
        np.testing.assert_allclose(fr.true_to_grid_matrix(eta),
                                   fr.R_UTM_TO_ENU @ fr.rot_eta(eta) @ fr.R_UTM_TO_ENU.T,
                                   atol=1e-15)
    eta = 0.1
    # True north has grid bearing eta: grid (east, north) = (sin eta, cos eta).
    np.testing.assert_allclose(fr.true_to_grid_matrix(eta) @ [0, 1, 0],
                               [np.sin(eta), np.cos(eta), 0], atol=1e-15)


def test_R_utm_to_enu_read_only():
    with pytest.raises(ValueError):
        fr.R_UTM_TO_ENU[0, 0] = 1.0


# ---------------------------------------------- the key check: paper chain == ROS route


def _ros_route(alpha, beta, heading, pitch, roll, eta):
    beam_flu = FRD_TO_FLU @ (fr.rot_beta(beta) @ fr.rot_alpha(alpha))[:, 0]
    q = fr.quat_from_hpr(heading, pitch, roll)
    return fr.true_to_grid_matrix(eta) @ fr.quat_to_matrix(q) @ beam_flu


@settings(max_examples=300, deadline=None)
@given(angle, angle, angle, angle, angle, st.floats(-0.1, 0.1))
def test_paper_chain_equals_ros_route(alpha, beta, heading, pitch, roll, eta):
    v_paper = fr.paper_beam_vector(alpha, beta, heading, pitch, roll, eta)
    v_ros = _ros_route(alpha, beta, heading, pitch, roll, eta)
    np.testing.assert_allclose(v_paper, v_ros, atol=1e-12, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(v_paper), 1.0, atol=1e-12)


def test_paper_chain_equals_ros_route_grid_vectorised():
    rng = np.random.default_rng(RNG_SEED)
    n = 2000
    a, b, g, d, e = rng.uniform(-np.pi, np.pi, (5, n))
    eta = rng.uniform(-0.1, 0.1, n)
    v_paper = fr.paper_beam_vector(a, b, g, d, e, eta)
    assert v_paper.shape == (n, 3)
    # Same through the public sensor-beam and ping API.
    for i in range(0, n, 97):
        beam = fr.cone_beams(a[i], b[i])
        q = fr.quat_from_hpr(g[i], d[i], e[i])
        _, dirs = fr.beams_to_map(beam, np.zeros(3), np.eye(3), q, eta[i])
        np.testing.assert_allclose(dirs[0], v_paper[i], atol=1e-12, rtol=0)


def test_paper_chain_known_case():
    # Level vehicle heading east, beam straight ahead 15 deg down, no convergence:
    # map direction (cos 15, 0, -sin 15).
    a = np.radians(-15.0)
    v = fr.paper_beam_vector(a, 0.0, np.pi / 2, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(v, [np.cos(a), 0.0, np.sin(a)], atol=1e-15)
    # Heading north, beam 90 deg to starboard: points east.
    v = fr.paper_beam_vector(0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-15)
    # Heading north, convergence eta: the beam's grid bearing is eta.
    eta = np.radians(1.591)
    v = fr.paper_beam_vector(0.0, 0.0, 0.0, 0.0, 0.0, eta)
    np.testing.assert_allclose(np.arctan2(v[0], v[1]), eta, atol=1e-15)


def test_hpr_mapping_senses():
    # Nose up (paper pitch +) -> body x has positive world z.
    R = fr.quat_to_matrix(fr.quat_from_hpr(0.0, 0.3, 0.0))
    assert (R @ [1, 0, 0])[2] > 0
    # Starboard down (paper roll +) -> FLU -y (starboard) has negative world z.
    R = fr.quat_to_matrix(fr.quat_from_hpr(0.0, 0.0, 0.3))
    assert (R @ [0, -1, 0])[2] < 0
    # Heading 90 (east) -> body x along world +x.
    R = fr.quat_to_matrix(fr.quat_from_hpr(np.pi / 2, 0.0, 0.0))
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-15)


# ----------------------------------------------------------------------- beams


def test_cone_beams_paper_convention():
    b = fr.cone_beams(np.radians(-15.0), np.radians([-30.0, 0.0, 30.0]))
    assert b.shape == (3, 3)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-15)
    assert np.all(b[:, 2] < 0)                       # downward
    np.testing.assert_allclose(b[:, 2], np.sin(np.radians(-15.0)))  # a cone: same z
    assert b[2, 1] < 0 < b[0, 1]                     # beta > 0 to starboard (FLU y < 0)
    paper = np.stack([(fr.rot_beta(bb) @ fr.rot_alpha(np.radians(-15.0)))[:, 0]
                      for bb in np.radians([-30.0, 0.0, 30.0])])
    np.testing.assert_allclose(b, paper @ FRD_TO_FLU.T, atol=1e-15)


def test_plane_beams_laserscan_and_cone_equivalence():
    theta = fr.scan_azimuths(-0.5, 0.25, 5)
    np.testing.assert_allclose(theta, [-0.5, -0.25, 0.0, 0.25, 0.5])
    p = fr.plane_beams(theta)
    np.testing.assert_allclose(p[:, 2], 0.0)
    assert p[-1, 1] > 0                               # theta > 0 to port
    # Zero depression: cone with beta = -theta equals the plane.
    np.testing.assert_allclose(fr.cone_beams(0.0, -theta), p, atol=1e-15)
    # A plane tilted 15 deg down by the mount equals the cone only at theta = 0.
    mount = fr.rotation_rpy_deg([0.0, 15.0, 0.0])
    tilted = p @ mount.T
    cone = fr.cone_beams(np.radians(-15.0), -theta)
    np.testing.assert_allclose(tilted[2], cone[2], atol=1e-15)
    assert not np.allclose(tilted[0], cone[0])


def test_scan_azimuths_empty_and_bad():
    assert fr.scan_azimuths(0.0, 0.1, 0).shape == (0,)
    with pytest.raises(ValueError, match="n must be"):
        fr.scan_azimuths(0.0, 0.1, -1)
    with pytest.raises(ValueError, match="angle_increment"):
        fr.scan_azimuths(0.0, np.nan, 3)


# ------------------------------------------------------------------- quaternions


def test_quat_to_matrix_known_and_normalises():
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # yaw +90 deg
    R = fr.quat_to_matrix(3.0 * q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    rng = np.random.default_rng(RNG_SEED)
    qs = rng.normal(size=(4, 5, 4))
    Rs = fr.quat_to_matrix(qs)
    assert Rs.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-13)


def test_matrix_quat_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    q = _random_quats(rng, 500)
    # Include the Shepperd branches: 180 deg about each axis, identity.
    q = np.vstack([q, np.eye(4)])
    q2 = fr.matrix_to_quat(fr.quat_to_matrix(q))
    assert q2.shape == q.shape
    assert _same_rotation(q, q2)
    np.testing.assert_allclose(fr.quat_to_matrix(q2), fr.quat_to_matrix(q), atol=1e-13)
    assert np.all(q2[:, 3] >= 0)
    assert fr.matrix_to_quat(np.eye(3)).shape == (4,)


def test_quat_multiply_composes_matrices():
    rng = np.random.default_rng(RNG_SEED)
    a, b = _random_quats(rng, 50), _random_quats(rng, 50)
    np.testing.assert_allclose(fr.quat_to_matrix(fr.quat_multiply(a, b)),
                               fr.quat_to_matrix(a) @ fr.quat_to_matrix(b), atol=1e-13)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(fr.quat_rotate(a, v),
                               np.einsum("nij,nj->ni", fr.quat_to_matrix(a), v), atol=1e-13)


def test_quat_from_rpy_matches_fixed_axis_composition():
    rng = np.random.default_rng(RNG_SEED)
    for r, p, y in rng.uniform(-np.pi, np.pi, (20, 3)):
        Rx = fr.quat_to_matrix(fr.quat_from_rpy(r, 0, 0))
        Ry = fr.quat_to_matrix(fr.quat_from_rpy(0, p, 0))
        Rz = fr.quat_to_matrix(fr.quat_from_rpy(0, 0, y))
        np.testing.assert_allclose(fr.quat_to_matrix(fr.quat_from_rpy(r, p, y)), Rz @ Ry @ Rx,
                                   atol=1e-14)
    # tf2 setRPY(0, 0, pi/2) = (0, 0, sin 45, cos 45); positive ROS pitch is nose down.
    np.testing.assert_allclose(fr.quat_from_rpy(0, 0, np.pi / 2),
                               [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)
    R = fr.quat_to_matrix(fr.quat_from_rpy(0, 0.3, 0))
    assert (R @ [1, 0, 0])[2] < 0


@settings(max_examples=200, deadline=None)
@given(angle, tilt, angle)
def test_rpy_round_trip(roll, pitch, yaw):
    r, p, y = fr.rpy_from_quat(fr.quat_from_rpy(roll, pitch, yaw))
    np.testing.assert_allclose(p, pitch, atol=1e-10)
    np.testing.assert_allclose(np.angle(np.exp(1j * (r - roll))), 0.0, atol=1e-10)
    np.testing.assert_allclose(np.angle(np.exp(1j * (y - yaw))), 0.0, atol=1e-10)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 2 * np.pi, exclude_max=True), tilt, angle)
def test_hpr_round_trip(heading, pitch, roll):
    h, p, r = fr.hpr_from_quat(fr.quat_from_hpr(heading, pitch, roll))
    assert 0.0 <= h < 2 * np.pi
    np.testing.assert_allclose(np.angle(np.exp(1j * (h - heading))), 0.0, atol=1e-10)
    np.testing.assert_allclose(p, pitch, atol=1e-10)
    np.testing.assert_allclose(np.angle(np.exp(1j * (r - roll))), 0.0, atol=1e-10)


def test_rpy_gimbal_lock_consistent():
    q = fr.quat_from_rpy(0.4, np.pi / 2, 1.1)
    r, p, y = fr.rpy_from_quat(q)
    np.testing.assert_allclose(p, np.pi / 2)
    assert r == 0.0
    np.testing.assert_allclose(fr.quat_to_matrix(fr.quat_from_rpy(r, p, y)),
                               fr.quat_to_matrix(q), atol=1e-7)


def test_slerp_endpoints_midpoint_and_sign():
    q0 = fr.quat_from_rpy(0, 0, 0.0)
    q1 = fr.quat_from_rpy(0, 0, 1.0)
    np.testing.assert_allclose(fr.slerp(q0, q1, 0.0), q0, atol=1e-15)
    np.testing.assert_allclose(fr.slerp(q0, q1, 1.0), q1, atol=1e-15)
    np.testing.assert_allclose(fr.slerp(q0, q1, 0.5), fr.quat_from_rpy(0, 0, 0.5), atol=1e-15)
    # -q1 is the same rotation: interpolation still takes the short way.
    mid = fr.slerp(q0, -q1, 0.5)
    assert _same_rotation(mid, fr.quat_from_rpy(0, 0, 0.5))
    # Across +-pi yaw: 170 deg to -170 deg passes through 180, not 0.
    a = fr.quat_from_rpy(0, 0, np.radians(170))
    b = fr.quat_from_rpy(0, 0, np.radians(-170))
    _, _, y = fr.rpy_from_quat(fr.slerp(a, b, 0.5))
    np.testing.assert_allclose(abs(y), np.pi, atol=1e-12)
    # Identical inputs and vectorised fractions.
    np.testing.assert_allclose(fr.slerp(q1, q1, 0.3), q1, atol=1e-15)
    out = fr.slerp(q0, q1, np.array([0.0, 0.25, 1.0]))
    assert out.shape == (3, 4)
    np.testing.assert_allclose(out[1], fr.quat_from_rpy(0, 0, 0.25), atol=1e-15)


def test_rotation_rpy_deg():
    np.testing.assert_allclose(fr.rotation_rpy_deg([0, 0, 90]) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)
    np.testing.assert_allclose(fr.rotation_rpy_deg([10, 20, 30]),
                               fr.quat_to_matrix(fr.quat_from_rpy(*np.radians([10, 20, 30]))))
    with pytest.raises(ValueError, match="rpy_deg"):
        fr.rotation_rpy_deg([0, 0])


# ----------------------------------------------------------------- grid convergence


def test_grid_convergence_newport_value_and_pyproj_sign():
    crs = pyproj.CRS("EPSG:32619")
    to_map = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    x, y = to_map.transform(-71.4, 41.5)
    eta = fr.grid_convergence("EPSG:32619", x, y)
    assert isinstance(eta, float)
    assert abs(np.degrees(eta) - 1.591) < 0.001
    mc = pyproj.Proj(crs).get_factors(-71.4, 41.5).meridian_convergence
    np.testing.assert_allclose(np.degrees(eta), -mc, atol=1e-6)   # opposite sign to pyproj
    # A true bearing gamma has grid bearing gamma + eta.
    v = fr.true_to_grid_matrix(eta) @ [np.sin(0.7), np.cos(0.7), 0.0]
    np.testing.assert_allclose(np.arctan2(v[0], v[1]), 0.7 + eta, atol=1e-14)


def test_grid_convergence_central_meridian_and_east():
    crs = pyproj.CRS("EPSG:32619")
    to_map = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    x, y = to_map.transform([-69.0, -67.0, -71.4], [41.5, 41.5, -30.0])
    gc = fr.GridConvergence(crs)
    eta = gc(np.asarray(x), np.asarray(y))
    assert eta.shape == (3,)
    assert abs(eta[0]) < 1e-9                    # on the central meridian
    assert eta[1] < 0                            # east of CM, north hemisphere
    assert eta[2] < 0                            # west of CM, south hemisphere
    mc = np.array([pyproj.Proj(crs).get_factors(lo, la).meridian_convergence
                   for lo, la in [(-69.0, 41.5), (-67.0, 41.5), (-71.4, -30.0)]])
    np.testing.assert_allclose(np.degrees(eta), -mc, atol=1e-6)


def test_grid_convergence_vectorised_and_cached():
    xs, ys = np.meshgrid(np.linspace(300e3, 320e3, 4), np.linspace(4.59e6, 4.60e6, 3))
    eta = fr.grid_convergence("EPSG:32619", xs, ys)
    assert eta.shape == (3, 4)
    assert np.all(np.isfinite(eta)) and np.all(eta > 0)
    scalar = fr.grid_convergence("EPSG:32619", xs[1, 2], ys[1, 2])
    np.testing.assert_allclose(eta[1, 2], scalar, atol=1e-15)
    assert fr._cached_convergence("EPSG:32619") is fr._cached_convergence("EPSG:32619")


def test_grid_convergence_bad_inputs():
    with pytest.raises(ValueError, match="projected"):
        fr.GridConvergence("EPSG:4326")
    with pytest.raises(ValueError, match="crs"):
        fr.GridConvergence("not a crs at all")
    with pytest.raises(ValueError, match="x must be finite"):
        fr.grid_convergence("EPSG:32619", np.nan, 4.6e6)


# ---------------------------------------------------------------------- ping geometry


def test_beams_to_map_identity_gives_sensor_beams():
    beams = fr.cone_beams(np.radians(-15.0), np.radians(np.arange(-58.75, 60.0, 2.5)))
    assert beams.shape == (48, 3)
    lever = np.array([1.2, 0.0, -0.3])
    offsets, dirs = fr.beams_to_map(beams, lever, np.eye(3), [0, 0, 0, 1], 0.0)
    np.testing.assert_allclose(dirs, beams, atol=1e-15)
    np.testing.assert_allclose(offsets, np.tile(lever, (48, 1)))


def test_beams_to_map_composition():
    rng = np.random.default_rng(RNG_SEED)
    beams = rng.normal(size=(10, 3)) * 3.0                    # not unit: normalised inside
    lever = rng.normal(size=3)
    mount = fr.rotation_rpy_deg([5.0, 20.0, -3.0])
    q = _random_quats(rng, 1)[0]
    eta = 0.03
    offsets, dirs = fr.beams_to_map(beams, lever, mount, q, eta)
    R = fr.true_to_grid_matrix(eta) @ fr.quat_to_matrix(q)
    unit = beams / np.linalg.norm(beams, axis=1, keepdims=True)
    np.testing.assert_allclose(dirs, unit @ (R @ mount).T, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(offsets, np.tile(R @ lever, (10, 1)), atol=1e-14)


def test_down_ray():
    q = fr.quat_from_hpr(np.pi / 2, 0.0, 0.0)          # heading east
    off, d = fr.down_ray([1.0, 0.0, -0.5], q, 0.0)
    np.testing.assert_allclose(off, [1.0, 0.0, -0.5], atol=1e-15)
    np.testing.assert_array_equal(d, [0.0, 0.0, -1.0])
    off, _ = fr.down_ray([1.0, 0.0, 0.0], fr.quat_from_hpr(0.0, 0.0, 0.0), 0.1)
    np.testing.assert_allclose(off, [np.sin(0.1), np.cos(0.1), 0.0], atol=1e-15)


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize("q, match", [
    ([0, 0, 0, 0], "zero norm"),
    ([0, 0, np.nan, 1], "finite"),
    ([0, 0, 1], r"\(\.\.\., 4\)"),
    ("abc", "numeric"),
])
def test_quat_to_matrix_rejects(q, match):
    with pytest.raises(ValueError, match=match):
        fr.quat_to_matrix(q)


def test_beams_to_map_rejects():
    good = dict(beam_dirs_sensor=np.array([[1.0, 0, 0]]), mount_xyz=np.zeros(3),
                mount_rotation=np.eye(3), attitude_q=[0, 0, 0, 1], eta=0.0)
    cases = [
        ("beam_dirs_sensor", np.array([1.0, 0, 0]), r"beam_dirs_sensor must have shape"),
        ("beam_dirs_sensor", np.zeros((2, 3)), "zero-length"),
        ("beam_dirs_sensor", np.array([[np.inf, 0, 0]]), "beam_dirs_sensor must be finite"),
        ("mount_xyz", np.zeros(2), r"mount_xyz must have shape \(3,\)"),
        ("mount_rotation", np.eye(2), "mount_rotation must have shape"),
        ("mount_rotation", 2 * np.eye(3), "mount_rotation must be a rotation"),
        ("mount_rotation", np.diag([1.0, 1.0, -1.0]), "mount_rotation must be a rotation"),
        ("attitude_q", [0, 0, 0, 0], "attitude_q has zero norm"),
        ("attitude_q", [[0, 0, 0, 1]], r"attitude_q must have shape \(4,\)"),
        ("eta", [0.1, 0.2], "eta must be a scalar"),
        ("eta", np.nan, "eta must be finite"),
    ]
    for key, value, match in cases:
        kwargs = dict(good, **{key: value})
        with pytest.raises(ValueError, match=match):
            fr.beams_to_map(**kwargs)
    with pytest.raises(ValueError, match="mount_xyz"):
        fr.down_ray([0, 0], [0, 0, 0, 1])


def test_other_rejections():
    with pytest.raises(ValueError, match="R must be a rotation"):
        fr.matrix_to_quat(np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"R must have shape"):
        fr.matrix_to_quat(np.eye(4))
    with pytest.raises(ValueError, match="depression"):
        fr.cone_beams(np.nan, [0.0])
    with pytest.raises(ValueError, match="broadcast"):
        fr.cone_beams([0.1, 0.2], [0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="angles"):
        fr.plane_beams(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="heading"):
        fr.quat_from_hpr(np.inf, 0.0, 0.0)
    with pytest.raises(ValueError, match="q1"):
        fr.slerp([0, 0, 0, 1], [0, 0, 0, 0], 0.5)
    with pytest.raises(ValueError, match="alpha"):
        fr.paper_beam_vector(np.nan, 0, 0, 0, 0, 0)


def test_core_frames_imports_no_ros():
    import subprocess
    import sys
    code = ("import sys, bathy_fix.core.frames; "
            "bad = [m for m in sys.modules if m.split('.')[0] == 'rclpy' or m.endswith('_msgs')]; "
            "assert not bad, bad")
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
       st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
@settings(max_examples=60, deadline=None)
def test_single_quaternion_path_equals_the_batched_one(a, b):
    """One (4,) float quaternion takes a scalar path: same results as a batch of one."""
    a, b = np.asarray(a), np.asarray(b)
    a = a if np.linalg.norm(a) > 1e-3 else np.array([0.0, 0.0, 0.0, 1.0])
    b = b if np.linalg.norm(b) > 1e-3 else np.array([0.0, 0.0, 0.0, 1.0])
    assert np.allclose(fr.quat_to_matrix(a), fr.quat_to_matrix(a[None])[0], atol=1e-12)
    assert np.allclose(fr.quat_multiply(a, b), fr.quat_multiply(a[None], b[None])[0],
                       atol=1e-12)


def test_single_quaternion_path_rejects_bad_input():
    with pytest.raises(ValueError, match="q must be finite"):
        fr.quat_to_matrix(np.array([np.nan, 0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="q has zero norm"):
        fr.quat_to_matrix(np.zeros(4))
    with pytest.raises(ValueError, match="q2 has zero norm"):
        fr.quat_multiply(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(4))
