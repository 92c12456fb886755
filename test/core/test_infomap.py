"""Tests of bathy_fix.core.infomap: the vectorised CRLB, summaries, lattice maps, routes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate, optimize, stats

from bathy_fix.core import estimator as E
from bathy_fix.core import frames as F
from bathy_fix.core import infomap as I
from bathy_fix.core import terrain as T
from bathy_fix.core.bathymetry import BathymetryMap
from bathy_fix.core.mapio import read_grid

DEMO = "maps/demo_bay.tif"


@pytest.fixture(scope="module")
def demo():
    return BathymetryMap.from_file(DEMO)


@pytest.fixture(scope="module")
def bowl():
    """A smooth elliptic bowl (no occlusion anywhere), UTM 19N near the demo site."""
    x = np.arange(0.0, 305.0, 5.0) + T.DEMO_ORIGIN[0]
    y = np.arange(0.0, 305.0, 5.0) + T.DEMO_ORIGIN[1]
    u, v = np.meshgrid(x - x[0] - 150.0, y - y[0] - 150.0)
    z = -40.0 + 3e-3 * u**2 + 1.5e-3 * v**2 + 1e-3 * u * v
    return BathymetryMap.from_grid(x, y, z, crs=T.DEMO_CRS)


def _crlb_ref(bmap, pos, heading, sensor, pitch=0.0, roll=0.0):
    """estimator.crlb at pos for the sensor's noise-free ping (the per-position route)."""
    ping = I.predicted_ping(bmap, pos, heading, sensor, pitch=pitch, roll=roll)
    return E.crlb(bmap, ping, pos, noise=sensor.noise,
                  min_cos_incidence=sensor.min_cos_incidence, max_range=sensor.max_range,
                  map_sigma=sensor.map_sigma)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ----------------------------------------------------------------------------- the bound
@pytest.mark.parametrize("variant", ["default", "mounts_laplace", "grid_heading"])
def test_vectorised_bound_equals_crlb(demo, variant):
    sensor = I.default_sensor()
    pitch, roll = 0.0, 0.0
    if variant == "mounts_laplace":
        sensor = I.default_sensor(sonar_mount_xyz=np.array([1.2, 0.1, -0.3]),
                                  sonar_mount_rotation=F.rotation_rpy_deg((2.0, 10.0, -3.0)),
                                  dvl_mount_xyz=np.array([-0.5, 0.0, -0.2]), noise="laplace",
                                  range_cv=0.03, range_sigma_min=0.5)
        pitch, roll = 0.04, -0.03
    elif variant == "grid_heading":
        sensor = I.default_sensor(heading_reference="grid")
    rng = np.random.default_rng(7)
    n = 60
    # random positions over the whole map (flat, slopes, rough, sand waves, edges)
    x = rng.uniform(demo.x[0], demo.x[-1], n)
    y = rng.uniform(demo.y[0], demo.y[-1], n)
    pos = I.positions_at_altitude(demo, x, y, rng.uniform(8.0, 30.0, n))
    hd = rng.uniform(0.0, 2 * np.pi, n)
    b = I.bounds_at(demo, pos, hd, sensor, pitch=pitch, roll=roll)
    checked = 0
    for i in range(n):
        if not np.all(np.isfinite(pos[i])):
            assert np.all(np.isnan(b.covariance[i])) and b.n_rays[i] == 0
            continue
        ref = _crlb_ref(demo, pos[i], hd[i], sensor, pitch, roll)
        assert _rel(b.covariance[i], ref) < 1e-9, (i, pos[i])
        checked += 1
    assert checked > 40


def test_bound_chunking_and_progress(demo):
    rng = np.random.default_rng(3)
    r = T.DEMO_REGIONS["rough"]
    pos = I.positions_at_altitude(demo, rng.uniform(r.xmin, r.xmax, 300),
                                  rng.uniform(r.ymin, r.ymax, 300), 15.0)
    pos[5] = np.nan  # one off-map row
    done = []
    a = I.bounds_at(demo, pos, 0.7, chunk_rays=49 * 7, progress=done.append)
    b = I.bounds_at(demo, pos, np.full(300, 0.7))
    assert sum(done) == 300 and len(done) > 10
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(a.n_rays, b.n_rays)
    assert a.n_rays[5] == 0 and np.isnan(a.covariance[5]).all()


def test_grid_convergence_is_applied(demo):
    """A true heading h is the grid heading h + eta (eta = +1.6 deg at the demo site)."""
    cx, cy = T.DEMO_REGIONS["rough"].center
    pos = I.positions_at_altitude(demo, cx, cy, 15.0)[None]
    eta = F.grid_convergence(demo.crs, cx, cy)
    assert math.degrees(eta) == pytest.approx(1.6, abs=0.1)
    true = I.bounds_at(demo, pos, 0.3, I.default_sensor())
    grid = I.bounds_at(demo, pos, 0.3 + eta, I.default_sensor(heading_reference="grid"))
    ignored = I.bounds_at(demo, pos, 0.3, I.default_sensor(heading_reference="grid"))
    np.testing.assert_allclose(true.covariance, grid.covariance, rtol=1e-9)
    assert _rel(ignored.covariance[0], true.covariance[0]) > 1e-3  # eta matters
    # an explicit eta overrides the computed one
    given = I.bounds_at(demo, pos, 0.3 + eta, I.default_sensor(), eta=0.0)
    np.testing.assert_allclose(given.covariance, grid.covariance, rtol=1e-9)


# ----------------------------------------------------------------------------- observability
def test_flat_seafloor_is_unobservable():
    m = BathymetryMap.from_grid(*T.flat(-30.0, extent=(300.0, 300.0)), crs=T.DEMO_CRS)
    im = I.infomap(m, 10.0, np.radians([0.0, 90.0]), step=6)
    assert np.all(np.isnan(im.band("sigma_h")))
    assert np.all(np.isnan(im.band("cep90")))
    assert np.all(im.band("observable_fraction") == 0)
    # the rays still hit: it is the geometry, not a lack of data
    assert np.nanmax(im.band("n_rays")) == 49
    raw = I.summarize(I.bounds_at(m, I.positions_at_altitude(m, 150.0, 150.0, 10.0)[None],
                                  0.0), mask=False)
    assert raw["semi_minor"][0] > 1e3  # both horizontal axes unobservable
    assert raw["sigma_z"][0] < 0.2      # z is fixed by the DVL and the ranges


def test_demo_bay_regions(demo):
    """The 'flat' plain is unobservable, the 'rough' outcrops give sub-2 m fixes."""
    im = I.infomap(demo, 20.0, 0.0, step=8)
    X, Y = np.meshgrid(im.x, im.y)
    sig = im.band("sigma_h")
    flat = T.DEMO_REGIONS["flat"].contains(X, Y)
    rough = T.DEMO_REGIONS["rough"].contains(X, Y)
    assert flat.sum() > 100 and rough.sum() > 50
    assert np.all(np.isnan(sig[flat]))
    assert np.mean(np.isfinite(sig[rough])) > 0.95
    assert np.nanmedian(sig[rough]) < 2.0
    # off-map / holes are NaN everywhere, incl. n_rays stays defined only on the map
    assert np.all(np.isnan(im.bands[:, ~np.isfinite(demo.elevation(X, Y))]))


@pytest.mark.parametrize("direction", [90.0, 30.0])
def test_single_ridge_ellipse_along_the_ridge(direction):
    """Position across a straight ridge is determined; along it, not: the error ellipse is
    a needle whose major axis runs along the crest."""
    t = T.single_ridge(5.0, 20.0, direction, -30.0, extent=(400.0, 400.0))
    m = BathymetryMap.from_grid(*t, crs=None)
    th = math.radians(direction)
    along = np.array([math.cos(th), math.sin(th)])
    across = np.array([-math.sin(th), math.cos(th)])
    pts = [200.0 + s * across + a * along for s in (-25.0, -10.0, 0.0, 15.0)
           for a in (-30.0, 30.0)]
    pts = np.array(pts)
    pos = I.positions_at_altitude(m, pts[:, 0], pts[:, 1], 10.0)
    for heading in (0.0, 1.0, 2.2):
        s = I.summarize(I.bounds_at(m, pos, heading), mask=False)
        assert np.all(s["semi_minor"] < 3.0)
        assert np.all(s["semi_major"] / s["semi_minor"] > 100.0)
        diff = (s["orientation"] - direction + 90.0) % 180.0 - 90.0
        assert np.all(np.abs(diff) < 0.5), s["orientation"]
        assert not s["observable"].any()  # an infinite ridge never fixes the along-axis
    # the masked figures say so: NaN
    im = I.infomap(m, 10.0, 0.0, step=8)
    assert np.all(np.isnan(im.band("sigma_h")))


@pytest.mark.slow
def test_bound_against_monte_carlo_scatter(bowl):
    """Empirical horizontal error of estimate_fix over 200 noisy pings vs the predicted bound.

    Smooth terrain (a bowl: no occlusion), local refinement from the truth +- 0.5 m.  The
    data carry no map error, so the bound and the fixes assume none (``map_sigma`` 0): with
    the default 0.2 m the DVL's 0.1 m counts as 0.22 m in the bound only, and the scatter
    sat 10-25 % below it (ratios 0.75-0.91 once the fix's measured-sigma bias was removed).
    """
    sensor = I.default_sensor(map_sigma=0.0)
    cfg = E.FixConfig(map_sigma=0.0)
    rng = np.random.default_rng(20240607)
    B = sensor.beams.shape[0]
    cx, cy = bowl.x[0] + 150.0, bowl.y[0] + 150.0
    for dx, dy, hd in ((0.0, 0.0, 0.0), (20.0, -10.0, 1.0), (-15.0, 15.0, 2.5)):
        p = I.positions_at_altitude(bowl, cx + dx, cy + dy, 15.0)
        C = I.bounds_at(bowl, p[None], hd, sensor).covariance[0]
        predicted = math.sqrt(C[0, 0] + C[1, 1])
        t = I.predicted_ping(bowl, p, hd, sensor).ranges
        eta = F.grid_convergence(bowl.crs, p[0], p[1])
        err = []
        for _ in range(200):
            sig = np.maximum(sensor.range_cv * t[:B], sensor.range_sigma_min)
            ranges = t[:B] + rng.standard_normal(B) * sig
            alt = t[B] + rng.standard_normal() * sensor.dvl_sigma
            ping = I.sensor_ping(sensor, ranges, alt, hd, eta=eta)
            start = p + np.r_[rng.normal(0.0, 0.5, 2), 0.0]
            fix = E.estimate_fix(bowl, ping, start, None, config=cfg)
            assert fix.status != "off_map"
            err.append(fix.position - p)
        e = np.array(err)
        empirical = math.sqrt(np.mean(e[:, 0] ** 2) + np.mean(e[:, 1] ** 2))
        assert 0.75 < empirical / predicted < 1.25, (dx, dy, empirical, predicted)


# ----------------------------------------------------------------------------- summaries
def _cep_exact(smaj, smin, p=0.9):
    """CEP by adaptive quadrature (scipy.integrate.quad), integrating over the narrow axis
    for needle ellipses (the erf transition along the wide axis is too sharp for quad)."""
    k = smin / smaj

    def prob(r):
        if k < 0.3:
            def f(s):
                return stats.norm.pdf(s) * math.erf(
                    math.sqrt(max(r * r - (k * s) ** 2, 0.0)) / math.sqrt(2))
            return 2 * integrate.quad(f, 0, min(r / k, 12.0), epsabs=1e-15, epsrel=1e-13,
                                      limit=400)[0]

        def f(x):
            return stats.norm.pdf(x) * math.erf(math.sqrt(max(r * r - x * x, 0.0))
                                                / (k * math.sqrt(2)))
        return 2 * integrate.quad(f, 0, r, epsabs=1e-15, epsrel=1e-13, limit=400)[0]

    return smaj * optimize.brentq(lambda r: prob(r) - p, 0.0, 5.0, xtol=1e-15)


def test_cep_from_axes():
    # limits: 1-D Gaussian (k -> 0) and circular (k = 1)
    assert I.cep_from_axes(2.0, 0.0) == pytest.approx(2.0 * stats.norm.ppf(0.95), rel=1e-12)
    assert I.cep_from_axes(1.0, 1.0) == pytest.approx(math.sqrt(-2 * math.log(0.1)), rel=1e-9)
    assert I.cep_from_axes(1.0, 1.0, p=0.5) == pytest.approx(math.sqrt(2 * math.log(2)),
                                                             rel=1e-9)
    # against an independent quadrature, including needle ellipses
    for k in (0.001, 0.004, 0.0099, 0.013, 0.2, 0.55, 0.93):
        for p in (0.5, 0.9):
            assert I.cep_from_axes(3.0, 3.0 * k, p) == pytest.approx(
                _cep_exact(3.0, 3.0 * k, p), rel=1e-9)
    # needle limit: r0 + k^2 / (2 r0)
    r0 = stats.norm.ppf(0.95)
    assert I.cep_from_axes(1.0, 1e-3) == pytest.approx(r0 + 1e-6 / (2 * r0), rel=1e-11)
    # against estimator.cep (whose 720-point polar quadrature holds for k >= 0.05)
    rng = np.random.default_rng(1)
    for _ in range(20):
        smaj = rng.uniform(0.1, 10.0)
        smin = smaj * rng.uniform(0.05, 1.0)
        c = np.diag([smaj**2, smin**2])
        assert I.cep_from_axes(smaj, smin) == pytest.approx(E.cep(c), rel=1e-8)
    # vectorised, order-free, NaN-propagating
    out = I.cep_from_axes(np.array([1.0, 0.5, np.nan]), np.array([0.5, 1.0, 1.0]))
    assert out[0] == pytest.approx(out[1]) and np.isnan(out[2])
    assert I.cep_from_axes(0.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="p must be"):
        I.cep_from_axes(1.0, 1.0, p=1.0)


def test_ellipse_axes_match_error_ellipse():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((50, 3, 3))
    C = A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(3)
    smaj, smin, ang = I.ellipse_axes(C)
    for i in range(50):
        a, b, o = E.error_ellipse(C[i])
        assert smaj[i] == pytest.approx(a, rel=1e-12)
        assert smin[i] == pytest.approx(b, rel=1e-12)
        assert (ang[i] - o + np.pi / 2) % np.pi - np.pi / 2 == pytest.approx(0.0, abs=1e-9)
        assert -np.pi / 2 < ang[i] <= np.pi / 2
    n = I.ellipse_axes(np.full((2, 2), np.nan))
    assert all(np.isnan(v) for v in n)


# ----------------------------------------------------------------------------- lattice
def test_infomap_lattice_and_bands(demo):
    im = I.infomap(demo, 20.0, 0.4, step=25)
    np.testing.assert_array_equal(im.x, demo.x[::25])
    np.testing.assert_array_equal(im.y, demo.y[::25])
    assert im.names == I.SINGLE_HEADING_BANDS
    assert im.bands.shape == (7, im.y.size, im.x.size)
    assert len(im.descriptions) == 7 and im.descriptions[0].startswith("sigma_h: ")
    # the lattice equals bounds_at at the same positions
    X, Y = np.meshgrid(im.x, im.y)
    pos = I.positions_at_altitude(demo, X.ravel(), Y.ravel(), 20.0)
    s = I.summarize(I.bounds_at(demo, pos, 0.4))
    for name in I.SINGLE_HEADING_BANDS:
        np.testing.assert_allclose(im.band(name).ravel(), s[name], rtol=1e-10,
                                   equal_nan=True, err_msg=name)
    sig = im.band("sigma_h")
    ok = np.isfinite(sig)
    smaj, smin = im.band("semi_major")[ok], im.band("semi_minor")[ok]
    np.testing.assert_allclose(sig[ok] ** 2, smaj**2 + smin**2, rtol=1e-9)
    assert np.all(smaj <= 10.0) and np.all(im.band("n_rays")[ok] >= 8)
    assert np.all(im.band("cep90")[ok] >= 1.6448 * smaj)
    with pytest.raises(ValueError, match="no band"):
        im.band("nope")


@pytest.mark.filterwarnings("ignore:All-NaN slice:RuntimeWarning",
                            "ignore:Mean of empty slice:RuntimeWarning")
def test_infomap_all_headings(demo):
    hs = np.radians([0.0, 90.0, 180.0, 270.0])
    im = I.infomap(demo, 20.0, hs, step=20)
    assert im.names == I.ALL_HEADINGS_BANDS
    singles = np.stack([I.infomap(demo, 20.0, h, step=20).band("sigma_h") for h in hs])
    worst = im.band("sigma_h")
    any_bad = np.isnan(singles).any(axis=0)
    np.testing.assert_array_equal(np.isnan(worst), any_bad | np.isnan(demo.elevation(
        *np.meshgrid(im.x, im.y))))
    np.testing.assert_allclose(worst[~any_bad], np.nanmax(singles, axis=0)[~any_bad],
                               rtol=1e-12)
    frac = im.band("observable_fraction")
    on = np.isfinite(frac)
    np.testing.assert_allclose(frac[on], np.mean(np.isfinite(singles), axis=0)[on])
    mean = im.band("sigma_h_mean")
    np.testing.assert_allclose(mean[on & (frac > 0)],
                               np.nanmean(singles, axis=0)[on & (frac > 0)], rtol=1e-12)
    wh = im.band("worst_heading")
    idx = np.argmax(np.where(np.isnan(singles), np.inf, singles), axis=0)
    np.testing.assert_allclose(wh[on], np.degrees(hs)[idx][on])
    assert im.descriptions[0].startswith("sigma_h: worst heading")


def test_infomap_bad_input(demo):
    with pytest.raises(ValueError, match="altitude"):
        I.infomap(demo, -1.0)
    with pytest.raises(ValueError, match="step"):
        I.infomap(demo, 10.0, step=0)
    with pytest.raises(ValueError, match="at least 2 x 2"):
        I.infomap(demo, 10.0, step=400)
    with pytest.raises(ValueError, match="headings"):
        I.infomap(demo, 10.0, headings=[np.nan])
    with pytest.raises(ValueError, match="positions"):
        I.bounds_at(demo, np.zeros((4, 2)), 0.0)
    with pytest.raises(ValueError, match="heading"):
        I.bounds_at(demo, np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="altitude"):
        I.positions_at_altitude(demo, 0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- sensor
def test_sensor_model_validation():
    with pytest.raises(ValueError, match="beams"):
        I.SensorModel(beams=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="beams"):
        I.SensorModel(beams=np.zeros((3, 3)))
    good = I.default_sensor()
    for field, value in (("range_cv", -0.1), ("range_sigma_min", 0.0), ("dvl_sigma", np.nan),
                         ("noise", "cauchy"), ("heading_reference", "magnetic"),
                         ("min_cos_incidence", 1.0), ("min_rays", 0), ("max_range", -5.0),
                         ("max_horizontal_sigma", 0.0), ("depth_sigma", -1.0),
                         ("sonar_mount_xyz", np.zeros(2)),
                         ("sonar_mount_rotation", 2 * np.eye(3))):
        with pytest.raises(ValueError, match=field):
            replace(good, **{field: value})
    assert good.n_rays == 49 and good.kinds[-1] == E.DVL and good.kinds[0] == E.SONAR
    assert "48 beams + DVL" in repr(good)


def test_predicted_ping_is_noise_free(demo):
    cx, cy = T.DEMO_REGIONS["rough"].center
    p = I.positions_at_altitude(demo, cx, cy, 15.0)
    ping = I.predicted_ping(demo, p, 1.0)
    assert ping.n_rays == 49 and ping.kinds[-1] == E.DVL
    assert ping.ranges[-1] == pytest.approx(15.0, abs=1e-9)
    fix = E.estimate_fix(demo, ping, p + np.array([1.0, -1.0, 0.0]))
    assert fix.ok
    np.testing.assert_allclose(fix.position, p, atol=1e-3)
    np.testing.assert_allclose(fix.covariance, _crlb_ref(demo, p, 1.0, I.default_sensor()),
                               rtol=1e-6)


# ----------------------------------------------------------------------------- routes
def test_route_samples():
    d, xy, leg = I.route_samples([[0.0, 0.0], [10.0, 0.0], [10.0, 7.0]], 4.0)
    np.testing.assert_allclose(d, [0, 4, 8, 10, 12, 16, 17])
    np.testing.assert_allclose(xy[-1], [10.0, 7.0])
    np.testing.assert_allclose(xy[3], [10.0, 0.0])
    np.testing.assert_array_equal(leg, [0, 0, 0, 1, 1, 1, 1])
    with pytest.raises(ValueError, match="coincide"):
        I.route_samples([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]], 1.0)
    with pytest.raises(ValueError, match="W >= 2"):
        I.route_samples([[0.0, 0.0]], 1.0)
    with pytest.raises(ValueError, match="spacing"):
        I.route_samples([[0.0, 0.0], [1.0, 1.0]], 0.0)


def test_evaluate_route(demo):
    f, r = T.DEMO_REGIONS["flat"], T.DEMO_REGIONS["rough"]
    wps = np.array([[f.center[0], r.center[1]], [r.center[0], r.center[1]],
                    [r.center[0], r.ymin + 50.0]])
    rb = I.evaluate_route(demo, wps, [20.0, 20.0, 10.0], spacing=25.0, worth_sigma=2.0)
    n = rb.distance.size
    assert all(len(a) == n for a in rb[:-1])
    # heading defaults to the leg direction: grid bearing minus the convergence
    eta = F.grid_convergence(demo.crs, rb.x, rb.y)
    bearing = np.where(rb.leg == 0, np.pi / 2, np.pi)
    np.testing.assert_allclose(rb.heading, (bearing - eta) % (2 * np.pi), atol=1e-12)
    np.testing.assert_allclose(rb.altitude[[0, -1]], [20.0, 10.0])
    np.testing.assert_allclose(rb.z, demo.elevation(rb.x, rb.y) + rb.altitude)
    # the flat start is unobservable, the rough part worth fixing
    in_flat = f.contains(rb.x, rb.y)
    in_rough = r.contains(rb.x, rb.y)
    assert in_flat.any() and np.all(np.isnan(rb.sigma_h[in_flat]))
    assert not rb.worth_fixing[in_flat].any()
    assert np.mean(rb.worth_fixing[in_rough]) > 0.8
    np.testing.assert_array_equal(rb.worth_fixing, np.nan_to_num(rb.sigma_h, nan=99) <= 2.0)
    # equals bounds_at at the samples
    pos = np.column_stack([rb.x, rb.y, rb.z])
    s = I.summarize(I.bounds_at(demo, pos, rb.heading))
    np.testing.assert_allclose(rb.sigma_h, s["sigma_h"], rtol=1e-12, equal_nan=True)
    # given headings win over the leg direction
    rb2 = I.evaluate_route(demo, wps, 20.0, spacing=25.0, headings=[0.5, np.nan, 0.0])
    np.testing.assert_allclose(rb2.heading[rb2.leg == 0], 0.5)
    np.testing.assert_allclose(rb2.heading[rb2.leg == 1], (np.pi - eta[rb.leg == 1])
                               % (2 * np.pi), atol=1e-12)
    with pytest.raises(ValueError, match="altitude"):
        I.evaluate_route(demo, wps, [20.0, 10.0], spacing=25.0)
    with pytest.raises(ValueError, match="worth_sigma"):
        I.evaluate_route(demo, wps, 20.0, worth_sigma=0.0)
    with pytest.raises(ValueError, match="headings"):
        I.evaluate_route(demo, wps, 20.0, headings=[0.0, 1.0])


def test_core_does_not_import_ros():
    import subprocess
    import sys

    code = ("import sys, bathy_fix.core.infomap; "
            "bad = [m for m in sys.modules if m.startswith(('rclpy', 'rosbags', 'tqdm', "
            "'matplotlib')) or m.endswith('_msgs')]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_georeferencing_of_lattice_axes(demo, tmp_path):
    """Written on the lattice axes, the GeoTIFF's pixel centres are the lattice positions."""
    from bathy_fix.core.mapio import write_geotiff

    for step in (1, 3):
        x, y = I.lattice_axes(demo, step)
        path = tmp_path / f"s{step}.tif"
        write_geotiff(path, x, y, np.zeros((y.size, x.size)), demo.crs)
        g = read_grid(path)
        np.testing.assert_allclose(g.x, demo.x[::step], rtol=0, atol=1e-6)
        np.testing.assert_allclose(g.y, demo.y[::step], rtol=0, atol=1e-6)
        assert g.crs == demo.crs


# ----------------------------------------------------------------------------- tiles
@pytest.fixture(scope="module")
def holed_tif(tmp_path_factory):
    """A 150 x 130-node rough 5 m map with a hole, as a GeoTIFF: larger than a tile's
    window, so that 16-position tiles cross many window edges."""
    from bathy_fix.core.mapio import write_geotiff

    t = T.rough(seed=5, spacing=5.0, extent=(5.0 * 149, 5.0 * 129), relief_m=2.0,
                origin=(T.DEMO_ORIGIN[0] + 2000.0, T.DEMO_ORIGIN[1]))
    z = t.z.copy()
    z[40:51, 60:85] = np.nan
    path = tmp_path_factory.mktemp("tiles") / "holed.tif"
    write_geotiff(path, t.x, t.y, z, T.DEMO_CRS)
    return path


@pytest.mark.parametrize("headings, step", [(0.4, 1), (np.arange(3) * 2.1, 2)])
def test_tiled_equals_whole_map_bit_for_bit(holed_tif, headings, step):
    from bathy_fix.core.mapio import GridWindows

    grid = GridWindows(holed_tif)
    whole = I.infomap(BathymetryMap.from_file(holed_tif), 12.0, headings, step=step)
    tiles = I.lattice_tiles(whole.band("sigma_h").shape, 16)
    r = I.infomap_tile(grid, tiles[len(tiles) // 2], 12.0, headings, step=step)
    # the window is smaller than the map: the halo really cuts it
    assert (2 * r.halo + 16 * step) < min(grid.shape)
    tiled = I.infomap_tiled(grid, 12.0, headings, step=step, tile=16)
    assert tiled.names == whole.names
    np.testing.assert_array_equal(tiled.x, whole.x)
    np.testing.assert_array_equal(tiled.y, whole.y)
    np.testing.assert_array_equal(tiled.bands, whole.bands)  # NaN where NaN, else same bits
    assert np.isfinite(whole.band("sigma_h")).mean() > 0.5


def test_a_halo_short_of_the_footprint_changes_the_map(holed_tif):
    """The check above can fail: with 3 nodes of halo the tiles' rays leave their window."""
    from bathy_fix.core.mapio import GridWindows

    grid = GridWindows(holed_tif)
    whole = I.infomap(BathymetryMap.from_file(holed_tif), 12.0, 0.4)
    differ = 0
    for t in I.lattice_tiles(whole.band("sigma_h").shape, 16)[:6]:
        r = I.infomap_tile(grid, t, 12.0, 0.4, halo=3)
        ref = whole.bands[:, t.j0:t.j1, t.i0:t.i1]
        differ += np.count_nonzero(~np.all((r.bands == ref) | (np.isnan(r.bands)
                                                               & np.isnan(ref)), axis=0))
    assert differ > 100


def test_tile_result_fields(holed_tif):
    from bathy_fix.core.mapio import GridWindows

    grid = GridWindows(holed_tif)
    t = I.lattice_tiles((grid.shape[0], grid.shape[1]), 32)[0]
    r = I.infomap_tile(grid, t, 12.0, 0.0)
    assert r.tile == t and r.bands.shape == (len(I.SINGLE_HEADING_BANDS), 32, 32)
    assert r.on_map == 32 * 32 and r.elapsed > 0
    spacing = 5.0
    # the halo covers the footprint of the drop the window shows, plus the spline margin
    assert r.halo == math.ceil(r.reach / spacing) + I.SPLINE_MARGIN_NODES + 1
    assert I.footprint_reach(I.default_sensor(), 12.0) < r.reach <= 500.0
    with pytest.raises(ValueError, match="outside"):
        I.infomap_tile(grid, I.Tile(0, 0, 0, 500, 0, 4), 12.0)


def test_lattice_tiles_cover_the_lattice_once():
    tiles = I.lattice_tiles((37, 50), 16)
    cover = np.zeros((37, 50), int)
    for t in tiles:
        cover[t.j0:t.j1, t.i0:t.i1] += 1
    assert np.all(cover == 1) and len(tiles) == 3 * 4
    # north-up rows of whole 16-pixel blocks: tile row r spans raster rows 16 r .. 16 r + 15
    assert [(t.row, t.col) for t in tiles][:5] == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0)]
    assert tiles[0].j1 == 37 and tiles[0].j0 == 21
    assert tiles[-1].j0 == 0 and tiles[-1].shape == (5, 2)
    assert len({t.key for t in tiles}) == len(tiles) and tiles[5].key == "r00001c00001"
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="tile size"):
            I.lattice_tiles((10, 10), bad)


def test_footprint_reach_is_where_rays_meet_a_flat_floor():
    """Over a flat floor the bound is reached: each descending ray hits exactly
    drop / -d_z along itself; with lever arms it is the triangle inequality's |o_h| + |d_h| t,
    never short of the true reach."""
    rng = np.random.default_rng(3)
    x = np.arange(0.0, 2005.0, 5.0)
    flat = BathymetryMap.from_grid(x, x, np.full((x.size, x.size), -50.0))
    pos = np.array([1000.0, 1000.0, -30.0])
    arms = dict(sonar_mount_xyz=np.array([1.5, 0.3, -0.4]),
                dvl_mount_xyz=np.array([-0.6, 0.0, -0.3]))
    for mounts in ({}, arms):
        s = I.default_sensor(sonar_mount_rotation=F.rotation_rpy_deg((3.0, 8.0, -2.0)),
                             max_range=900.0, heading_reference="grid", **mounts)
        for heading, pitch, roll in [(0.0, 0.0, 0.0), (1.1, 0.05, -0.04)]:
            R = I._body_to_map(heading, pitch, roll, 0.0)
            off, dirs = I._rays(s, R)
            h = flat.raycast(pos + off[0], dirs[0], max_range=s.max_range)
            assert np.all(np.isfinite(h.t))
            reach = np.max(np.hypot(h.points[:, 0] - pos[0], h.points[:, 1] - pos[1]))
            got = I.footprint_reach(s, 20.0, heading, pitch=pitch, roll=roll)
            if not mounts:
                assert got == pytest.approx(reach, rel=1e-9)
            else:
                assert reach <= got <= reach + 2 * np.max(np.hypot(off[0, :, 0], off[0, :, 1]))
    # the paper's cone, level: drop / tan 15 deg
    assert I.footprint_reach(I.default_sensor(), 20.0) == pytest.approx(
        20.0 / math.tan(math.radians(15.0)), rel=1e-12)
    # no floor known: max_range; and never beyond it
    d = I.default_sensor(max_range=120.0)
    assert I.footprint_reach(d, math.inf) == pytest.approx(120.0 * math.cos(math.radians(15)))
    assert I.footprint_reach(d, 1e6, rng.uniform(0, 6, 5)) <= 120.0
    with pytest.raises(ValueError, match="drop"):
        I.footprint_reach(d, -1.0)


def test_spline_margin_rests_on_the_coefficient_decay():
    """A window's edge perturbs its spline's coefficients by SPLINE_DECAY per node inward."""
    from bathy_fix.core.spline import QuadraticSpline

    t = T.rough(seed=2, spacing=5.0, extent=(5.0 * 199, 5.0 * 9), relief_m=2.0)
    whole = QuadraticSpline(t.x, t.y, t.z).coef
    part = QuadraticSpline(t.x[60:], t.y, t.z[:, 60:]).coef
    err = np.max(np.abs(part - whole[:, 60:]), axis=0)       # by node from the window edge
    rate = np.exp(np.polyfit(np.arange(2, 14), np.log(err[2:14]), 1)[0])
    assert rate == pytest.approx(I.SPLINE_DECAY, rel=0.05)
    assert I.SPLINE_DECAY ** I.SPLINE_MARGIN_NODES < 1e-18
