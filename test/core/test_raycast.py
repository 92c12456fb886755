"""Tests of the exact ray caster (bathy_fix.core.raycast via BathymetryMap.raycast).

Checks, in order: analytic ranges (planes, biquadratic surfaces, a paraboloid), the paper's
quartic (eq 15) against numpy polynomial composition, agreement with the marching + Brent
reference on rough terrain for every awkward ray family, holes, the Jacobian against central
finite differences, translation invariance, and bad input.

Where the exact caster and the reference disagree, the exact caster must be the earlier one
and its hit must be a genuine first crossing of scipy's independent spline (the reference can
step over two crossings that lie within one marching step); `_compare_with_reference` checks
that and returns the number of such cases.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import Polynomial
from scipy import ndimage
from scipy.interpolate import RectBivariateSpline

from bathy_fix.core import raycast as rc
from bathy_fix.core.bathymetry import BathymetryMap

RNG_SEED = 20071001
REF_STEP = 0.05  # m, marching step of the Brent reference
AGREE = 1e-6  # m

X0, Y0 = 322_000.0, 4_596_000.0  # UTM 19N-like map origin


# ----------------------------------------------------------------- helpers


def _rough_grid(seed: int, nx: int = 120, ny: int = 100, spacing: float = 5.0,
                relief: float = 10.0, trend: float = 0.0):
    """Gaussian-filtered noise with `relief` m peak to peak, plus `trend` * (x - x0)."""
    rng = np.random.default_rng(seed)
    x = X0 + spacing * np.arange(nx)
    y = Y0 + spacing * np.arange(ny)
    n = ndimage.gaussian_filter(rng.standard_normal((ny, nx)), 1.5)
    z = -60.0 + relief * (n - n.min()) / (n.max() - n.min())
    z += trend * (x - X0)[None, :]
    return x, y, z


@pytest.fixture(scope="module")
def rough():
    x, y, z = _rough_grid(RNG_SEED)
    return BathymetryMap.from_grid(x, y, z, crs="EPSG:32619")


@pytest.fixture(scope="module")
def sloped():
    """Rough terrain rising eastwards at ~8.5 deg (upward rays to the east hit it)."""
    x, y, z = _rough_grid(RNG_SEED + 1, trend=0.15)
    return BathymetryMap.from_grid(x, y, z, crs="EPSG:32619")


@pytest.fixture(scope="module")
def rbs_of():
    cache = {}

    def get(m: BathymetryMap) -> RectBivariateSpline:
        if id(m) not in cache:
            cache[id(m)] = RectBivariateSpline(m.y, m.x, m.z, kx=2, ky=2, s=0)
        return cache[id(m)]

    return get


def _dirs(depression: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """Unit vectors: depression (rad, + = down) and azimuth (rad, counter-clockwise from +x)."""
    c = np.cos(depression)
    return np.stack([c * np.cos(azimuth), c * np.sin(azimuth), -np.sin(depression)], axis=1)


def _origins_above(m: BathymetryMap, rng, n: int, alt_lo: float, alt_hi: float,
                   margin: float = 20.0) -> np.ndarray:
    x = rng.uniform(m.x[0] + margin, m.x[-1] - margin, n)
    y = rng.uniform(m.y[0] + margin, m.y[-1] - margin, n)
    return np.stack([x, y, m.elevation(x, y) + rng.uniform(alt_lo, alt_hi, n)], axis=1)


def _is_genuine_first_hit(rbs, o, d, t) -> bool:
    """t is a root of scipy's spline along the ray and the ray stays above it before t."""
    def f(s):
        p = o[None, :] + np.atleast_1d(s)[:, None] * d[None, :]
        return rbs.ev(p[:, 1], p[:, 0]) - p[:, 2]

    if abs(f(t)[0]) > 1e-6:
        return False
    s = np.linspace(0.0, t, max(2, int(t / 1e-3)))[:-1]
    return bool(np.all(f(s) <= 1e-9))


def _compare_with_reference(m, o, d, rbs, max_range=600.0, min_hits=1, step=REF_STEP):
    """Assert exact == reference (1e-6 m) or exact is the genuine earlier hit.

    Returns (hits, number of rays where the reference missed the first crossing).
    """
    t = m.raycast(o, d, max_range=max_range).t
    ref = m.raycast_reference(o, d, max_range=max_range, step=step)
    assert not np.any(np.isnan(t) & np.isfinite(ref)), "exact caster missed a hit"
    both = np.isfinite(t) & np.isfinite(ref)
    close = both & (np.abs(t - ref) <= AGREE)
    differ = np.isfinite(t) & ~close
    for r in np.flatnonzero(differ):
        assert np.isnan(ref[r]) or t[r] < ref[r], (r, t[r], ref[r])
        assert _is_genuine_first_hit(rbs, o[r], d[r], t[r]), (r, t[r], ref[r])
    assert np.isfinite(t).sum() >= min_hits
    return int(np.isfinite(t).sum()), int(differ.sum())


def _first_quadratic_root(A, B, C):
    """Smallest t >= 0 with A t^2 + B t + C = 0 (C < 0), NaN if none; stable formulas."""
    out = np.full(np.shape(A), np.nan)
    for k in range(out.size):
        a, b, c = A.flat[k], B.flat[k], C.flat[k]
        if abs(a) < 1e-14:
            roots = [-c / b] if b != 0 else []
        else:
            disc = b * b - 4 * a * c
            if disc < 0:
                continue
            q = -0.5 * (b + np.copysign(np.sqrt(disc), b))
            roots = [q / a, c / q] if q != 0 else [0.0]
        roots = [r for r in roots if r >= 0]
        if roots:
            out.flat[k] = min(roots)
    return out


# ----------------------------------------------------------------- analytic surfaces


def test_plane_ranges_slopes_and_jacobian_are_analytic():
    rng = np.random.default_rng(RNG_SEED)
    x = X0 + 5.0 * np.arange(60)
    y = Y0 + 5.0 * np.arange(50)
    for _ in range(5):
        gx, gy = rng.uniform(-0.4, 0.4, 2)
        c = -50.0
        plane = lambda px, py: c + gx * (px - X0) + gy * (py - Y0)  # noqa: E731
        m = BathymetryMap.from_grid(x, y, plane(*np.meshgrid(x, y)))
        n = 400
        o = _origins_above(m, rng, n, 1.0, 40.0, margin=100.0)
        d = _dirs(rng.uniform(np.radians(25), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
        d[:10, :2] = 0.0  # vertical
        d[:10, 2] = -1.0
        hits = m.raycast(o, d)
        D = d[:, 2] - gx * d[:, 0] - gy * d[:, 1]
        t = (plane(o[:, 0], o[:, 1]) - o[:, 2]) / D
        pts = o + t[:, None] * d
        inside = ((pts[:, 0] >= x[0]) & (pts[:, 0] <= x[-1])
                  & (pts[:, 1] >= y[0]) & (pts[:, 1] <= y[-1]))
        assert inside.sum() > 300
        np.testing.assert_allclose(hits.t[inside], t[inside], rtol=1e-10, atol=1e-9)
        assert np.all(np.isnan(hits.t[~inside]))
        np.testing.assert_allclose(hits.slope[inside],
                                   np.broadcast_to([gx, gy], (inside.sum(), 2)), atol=1e-9)
        jac = np.stack([-gx * np.ones(n), -gy * np.ones(n), np.ones(n)], 1) / (-D[:, None])
        np.testing.assert_allclose(hits.jacobian[inside], jac[inside], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(hits.points[inside], pts[inside], atol=1e-8)


def _quadratic_surface(c):
    """z = c0 x^2 + c1 x y + c2 y^2 + c3 x + c4 y + c5, in local coordinates (X0, Y0)."""
    def z(px, py):
        u, v = px - X0, py - Y0
        return c[0] * u * u + c[1] * u * v + c[2] * v * v + c[3] * u + c[4] * v + c[5]

    return z


def _quadratic_ray_roots(c, o, d):
    u, v = o[:, 0] - X0, o[:, 1] - Y0
    vx, vy, vz = d[:, 0], d[:, 1], d[:, 2]
    A = c[0] * vx**2 + c[1] * vx * vy + c[2] * vy**2
    B = (2 * c[0] * u * vx + c[1] * (u * vy + v * vx) + 2 * c[2] * v * vy + c[3] * vx
         + c[4] * vy - vz)
    C = _quadratic_surface(c)(o[:, 0], o[:, 1]) - o[:, 2]
    return _first_quadratic_root(A, B, C)


def test_biquadratic_surface_ranges_are_exact():
    """A general quadratic surface is reproduced exactly, so are its ray ranges."""
    rng = np.random.default_rng(RNG_SEED + 2)
    x = X0 + np.concatenate(([0.0], np.cumsum(rng.uniform(3.0, 7.0, 69))))  # non-uniform
    y = Y0 + 5.0 * np.arange(55)
    cx, cy = (x[-1] - x[0]) / 2, (y[-1] - y[0]) / 2
    for _ in range(4):
        k = rng.uniform(-2e-3, 2e-3, 3)
        c = np.array([k[0], k[1], k[2], -2 * k[0] * cx - k[1] * cy, -2 * k[2] * cy - k[1] * cx,
                      -50.0])
        surf = _quadratic_surface(c)
        m = BathymetryMap.from_grid(x, y, surf(*np.meshgrid(x, y)))
        n = 400
        o = _origins_above(m, rng, n, 2.0, 30.0, margin=40.0)
        d = _dirs(rng.uniform(np.radians(10), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
        t = _quadratic_ray_roots(c, o, d)
        pts = o + t[:, None] * d
        inside = ((pts[:, 0] >= x[0]) & (pts[:, 0] <= x[-1])
                  & (pts[:, 1] >= y[0]) & (pts[:, 1] <= y[-1]))
        assert inside.sum() > 250
        hits = m.raycast(o, d)
        np.testing.assert_allclose(hits.t[inside], t[inside], rtol=0, atol=1e-8)
        assert np.all(np.isnan(hits.t[~inside]))


def test_paraboloid_bowl_upward_and_outward_rays():
    """Rays from the bottom of a bowl, many pointing upward, hit its rising walls."""
    rng = np.random.default_rng(RNG_SEED + 3)
    x = X0 + 5.0 * np.arange(81)
    y = Y0 + 5.0 * np.arange(81)
    xc, yc = 200.0, 200.0
    kk = 1.0 / 400.0  # z = -80 + ((x-xc)^2 + (y-yc)^2) / 400: rises 100 m at the rim
    c = np.array([kk, 0.0, kk, -2 * kk * xc, -2 * kk * yc, -80.0 + kk * (xc**2 + yc**2)])
    surf = _quadratic_surface(c)
    m = BathymetryMap.from_grid(x, y, surf(*np.meshgrid(x, y)))
    n = 500
    r0 = rng.uniform(0.0, 60.0, n)
    th = rng.uniform(-np.pi, np.pi, n)
    ox = X0 + xc + r0 * np.cos(th)
    oy = Y0 + yc + r0 * np.sin(th)
    o = np.stack([ox, oy, surf(ox, oy) + rng.uniform(0.5, 10.0, n)], 1)
    d = _dirs(rng.uniform(-np.radians(30), np.radians(60), n), rng.uniform(-np.pi, np.pi, n))
    t = _quadratic_ray_roots(c, o, d)
    hits = m.raycast(o, d)
    pts = o + t[:, None] * d
    inside = ((pts[:, 0] >= x[0]) & (pts[:, 0] <= x[-1])
              & (pts[:, 1] >= y[0]) & (pts[:, 1] <= y[-1]))
    assert np.sum(inside & (d[:, 2] > 0)) > 100
    np.testing.assert_allclose(hits.t[inside], t[inside], rtol=0, atol=1e-8)
    assert np.all(np.isnan(hits.t[~inside]))


# ----------------------------------------------------------------- eq 15 and the quartic roots


def _composed_quartic(a, corner, o, d) -> np.ndarray:
    X = Polynomial([o[0] - corner[0], d[0]])
    Y = Polynomial([o[1] - corner[1], d[1]])
    p = sum(a[i, j] * X ** (2 - i) * Y ** (2 - j) for i in range(3) for j in range(3))
    q = p - Polynomial([o[2], d[2]])
    return np.pad(q.coef, (0, 5 - q.coef.size))[::-1]  # highest power first


def test_quartic_coefficients_equal_polynomial_composition(rough):
    rng = np.random.default_rng(RNG_SEED + 4)
    ncx, ncy = rough.spline.n_cells
    for _ in range(300):
        ix, iy = int(rng.integers(ncx)), int(rng.integers(ncy))
        a = rough.cell_coefficients(ix, iy)
        corner = rough.cell_corner(ix, iy)
        o = np.array([corner[0] + rng.uniform(-20, 20), corner[1] + rng.uniform(-20, 20),
                      rng.uniform(-70, -30)])
        d = _dirs(rng.uniform(-1.5, 1.5, 1), rng.uniform(-np.pi, np.pi, 1))[0]
        q = rc.quartic_coefficients(a, corner, o, d)
        ref = _composed_quartic(a, corner, o, d)
        np.testing.assert_allclose(q, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_quartic_root_is_the_casters_range(rough):
    """For hits inside a cell, the caster's t is the smallest root of that cell's quartic
    after the ray enters the cell (none is skipped), and the quartic vanishes there."""
    rng = np.random.default_rng(RNG_SEED + 5)
    n = 600
    o = _origins_above(rough, rng, n, 2.0, 30.0)
    d = _dirs(rng.uniform(np.radians(5), np.radians(80), n), rng.uniform(-np.pi, np.pi, n))
    hits = rough.raycast(o, d)
    ok = np.flatnonzero(np.isfinite(hits.t))
    assert ok.size > 500
    sp = rough.spline
    checked = 0
    for r in ok:
        t = hits.t[r]
        px, py = hits.points[r, :2]
        ix, iy = sp.cell_index(np.array([px]), np.array([py]))
        ix, iy = int(ix[0]), int(iy[0])
        x_lo, x_hi, y_lo, y_hi = sp.bx[ix], sp.bx[ix + 1], sp.by[iy], sp.by[iy + 1]
        if min(px - x_lo, x_hi - px, py - y_lo, y_hi - py) < 1e-6:
            continue  # on a cell edge: either neighbour's quartic applies
        q = rc.quartic_coefficients(sp.cell_coefficients(ix, iy), rough.cell_corner(ix, iy),
                                    o[r], d[r])
        scale = np.abs(q).max() * max(1.0, t) ** 4
        assert abs(np.polyval(q, t)) <= 1e-9 * scale
        # the t-interval the ray spends in this cell
        with np.errstate(divide="ignore"):
            tx = np.sort([(x_lo - o[r, 0]) / d[r, 0], (x_hi - o[r, 0]) / d[r, 0]])
            ty = np.sort([(y_lo - o[r, 1]) / d[r, 1], (y_hi - o[r, 1]) / d[r, 1]])
        t_in = max(0.0, tx[0], ty[0])
        roots = np.roots(q)
        real = roots[np.abs(roots.imag) < 1e-7].real
        in_cell = real[(real >= t_in - 1e-9) & (real <= t + 1e-6)]
        assert in_cell.size >= 1
        assert abs(in_cell.min() - t) < 1e-5, (r, t, in_cell)
        checked += 1
    assert checked > 500


# ----------------------------------------------------------------- against the Brent reference


def test_random_rays_agree_with_reference(rough, rbs_of):
    rng = np.random.default_rng(RNG_SEED + 6)
    n = 300
    o = _origins_above(rough, rng, n, 5.0, 40.0)
    d = _dirs(rng.uniform(np.radians(8), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    hits, missed = _compare_with_reference(rough, o, d, rbs_of(rough), min_hits=250)
    assert missed <= 3


def test_vertical_rays(rough, rbs_of):
    rng = np.random.default_rng(RNG_SEED + 7)
    n = 300
    o = _origins_above(rough, rng, n, 0.1, 40.0, margin=0.0)
    # include nodes, cell corners and the map's own corners / edges
    sp = rough.spline
    o[:4, :2] = [[sp.bx[3], sp.by[5]], [rough.x[7], rough.y[9]], [sp.bx[0], sp.by[0]],
                 [sp.bx[-1], sp.by[-1]]]
    o[4:10, 0] = sp.bx[10]
    o[10:16, 1] = sp.by[-1]
    o[:16, 2] = rough.elevation(o[:16, 0], o[:16, 1]) + 5.0
    d = np.tile([0.0, 0.0, -1.0], (n, 1))
    t = rough.raycast(o, d).t
    np.testing.assert_allclose(t, o[:, 2] - rbs_of(rough).ev(o[:, 1], o[:, 0]), rtol=0,
                               atol=1e-9)
    _compare_with_reference(rough, o, d, rbs_of(rough), min_hits=n)
    # straight up: never a hit
    assert np.all(np.isnan(rough.raycast(o, -d).t))


def test_rays_along_cell_edges(rough, rbs_of):
    rng = np.random.default_rng(RNG_SEED + 8)
    sp = rough.spline
    n = 200
    o = _origins_above(rough, rng, n, 3.0, 30.0)
    dep = rng.uniform(np.radians(5), np.radians(60), n)
    c, s = np.cos(dep), np.sin(dep)
    sign = rng.choice([-1.0, 1.0], n)
    half = n // 2
    # first half: x0 on a knot-cell boundary, vx = 0; second half: y0 on one, vy = 0
    o[:half, 0] = sp.bx[rng.integers(1, sp.bx.size - 1, half)]
    o[half:, 1] = sp.by[rng.integers(1, sp.by.size - 1, n - half)]
    d = np.zeros((n, 3))
    d[:half, 1] = sign[:half] * c[:half]
    d[half:, 0] = sign[half:] * c[half:]
    d[:, 2] = -s
    # a few along the map's outer edges
    o[:5, 0] = sp.bx[0]
    o[half:half + 5, 1] = sp.by[-1]
    o[:, 2] = rough.elevation(o[:, 0], o[:, 1]) + rng.uniform(3.0, 30.0, n)
    assert np.all(np.isfinite(o))
    _compare_with_reference(rough, o, d, rbs_of(rough), min_hits=150)


def test_rays_through_cell_corners(rough, rbs_of):
    """Diagonal rays whose horizontal track passes exactly through knot-cell corners."""
    rng = np.random.default_rng(RNG_SEED + 9)
    sp = rough.spline
    n = 200
    i = rng.integers(4, sp.bx.size - 4, n)
    j = rng.integers(4, sp.by.size - 4, n)
    sx = rng.choice([-1.0, 1.0], n)
    sy = rng.choice([-1.0, 1.0], n)
    back = 5.0 * rng.integers(1, 3, n)  # 1 or 2 interior cells back along the diagonal
    ox = sp.bx[i] - sx * back
    oy = sp.by[j] - sy * back
    o = np.stack([ox, oy, rough.elevation(ox, oy) + rng.uniform(2.0, 20.0, n)], 1)
    dep = rng.uniform(np.radians(5), np.radians(70), n)
    h = np.cos(dep) / np.sqrt(2.0)
    d = np.stack([sx * h, sy * h, -np.sin(dep)], 1)
    # the corner parameters in x and y are bit-identical: the walk steps diagonally
    assert np.all((sp.bx[i] - ox) / d[:, 0] == (sp.by[j] - oy) / d[:, 1])
    _compare_with_reference(rough, o, d, rbs_of(rough), min_hits=180)


def test_nearly_grazing_rays(rough, rbs_of):
    rng = np.random.default_rng(RNG_SEED + 10)
    n = 150
    o = _origins_above(rough, rng, n, 1.0, 8.0)
    d = _dirs(rng.uniform(np.radians(0.2), np.radians(3.0), n), rng.uniform(-np.pi, np.pi, n))
    hits, missed = _compare_with_reference(rough, o, d, rbs_of(rough), min_hits=60)
    assert missed <= 5


def test_coarse_reference_steps_over_crossings_the_exact_caster_finds(rough, rbs_of):
    """With a 3 m march the reference jumps over ridge tops that grazing rays clip; the exact
    caster reports those earlier, genuine hits (checked on scipy's spline)."""
    rng = np.random.default_rng(RNG_SEED + 10)
    n = 150
    o = _origins_above(rough, rng, n, 1.0, 8.0)
    d = _dirs(rng.uniform(np.radians(0.2), np.radians(3.0), n), rng.uniform(-np.pi, np.pi, n))
    hits, missed = _compare_with_reference(rough, o, d, rbs_of(rough), min_hits=60, step=3.0)
    assert missed >= 1


def test_upward_rays_hit_a_rising_slope(sloped, rbs_of):
    rng = np.random.default_rng(RNG_SEED + 11)
    n = 200
    o = _origins_above(sloped, rng, n, 0.5, 3.0)
    o[:, 0] = rng.uniform(sloped.x[0] + 10, sloped.x[0] + 300, n)
    o[:, 2] = sloped.elevation(o[:, 0], o[:, 1]) + rng.uniform(0.5, 3.0, n)
    d = _dirs(-rng.uniform(np.radians(0.5), np.radians(5.0), n),
              rng.uniform(-np.radians(30), np.radians(30), n))
    assert np.all(d[:, 2] > 0)
    _compare_with_reference(sloped, o, d, rbs_of(sloped), min_hits=150)


def test_rays_leaving_the_map_give_nan(rough, rbs_of):
    rng = np.random.default_rng(RNG_SEED + 12)
    n = 100
    o = _origins_above(rough, rng, n, 20.0, 40.0, margin=0.0)
    o[:, 0] = rough.x[-1] - rng.uniform(0.0, 10.0, n)  # near the east edge
    o[:, 2] = rough.elevation(o[:, 0], o[:, 1]) + rng.uniform(20.0, 40.0, n)
    half = n // 2
    d = _dirs(np.concatenate([rng.uniform(np.radians(1), np.radians(10), half),  # shallow
                              -rng.uniform(0.0, np.radians(20), n - half)]),  # upward
              rng.uniform(-np.radians(45), np.radians(45), n))  # eastwards, out of the map
    assert np.all(np.isnan(rough.raycast(o, d).t))
    assert np.all(np.isnan(rough.raycast_reference(o, d, max_range=600.0, step=REF_STEP)))
    # control: the same rays turned round (westwards, downward) do hit
    back = d * np.array([-1.0, -1.0, 1.0])
    back[:, 2] = -np.abs(back[:, 2]) - 0.2
    assert np.isfinite(rough.raycast(o, back).t).mean() > 0.9
    # origins outside the map, even above it and pointing in, give NaN
    out = np.array([[rough.x[0] - 1.0, rough.y[5], -20.0], [rough.x[5], rough.y[-1] + 1.0, -20.0]])
    assert np.all(np.isnan(rough.raycast(out, [[1.0, 0, -1], [0, -1, -1]]).t))


def test_max_range(rough):
    rng = np.random.default_rng(RNG_SEED + 13)
    n = 400
    o = _origins_above(rough, rng, n, 5.0, 40.0)
    d = _dirs(rng.uniform(np.radians(8), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    full = rough.raycast(o, d).t
    assert np.isfinite(full).sum() > 350
    for max_range in [15.0, 40.0, 90.0]:
        t = rough.raycast(o, d, max_range=max_range).t
        beyond = ~(full <= max_range)
        assert np.all(np.isnan(t[beyond]))
        # the last cell's interval is cut at max_range: same root to round-off
        np.testing.assert_allclose(t[~beyond], full[~beyond], rtol=0, atol=1e-9)
        assert 0 < (~beyond).sum() < n
    r = np.flatnonzero(np.isfinite(full))[0]
    assert np.isnan(rough.raycast(o[r], d[r], max_range=full[r] * (1 - 1e-9)).t[0])
    assert abs(rough.raycast(o[r], d[r], max_range=full[r] * (1 + 1e-9)).t[0] - full[r]) < 1e-9


def test_origin_below_the_seafloor_gives_nan(rough):
    rng = np.random.default_rng(RNG_SEED + 14)
    n = 200
    o = _origins_above(rough, rng, n, -3.0, -0.01)
    d = _dirs(rng.uniform(-np.pi / 2, np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    d[:5] = [0.0, 0.0, 1.0]
    d[5:10] = [0.0, 0.0, -1.0]
    assert np.all(np.isnan(rough.raycast(o, d).t))
    assert np.all(np.isnan(rough.raycast_reference(o, d, max_range=200.0, step=REF_STEP)))
    # control: lifted above the seafloor the downward ones hit
    o[:, 2] += 3.5
    assert np.all(np.isfinite(rough.raycast(o[5:10], d[5:10]).t))


def test_parallel_batch_equals_serial(rough):
    rng = np.random.default_rng(RNG_SEED + 15)
    n = 3 * rc.PARALLEL_MIN_RAYS + 17
    o = _origins_above(rough, rng, n, 5.0, 40.0)
    d = _dirs(rng.uniform(np.radians(8), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    batch = rough.raycast(o, d)
    k = rc.PARALLEL_MIN_RAYS - 1
    parts = [rough.raycast(o[i:i + k], d[i:i + k]).t for i in range(0, n, k)]
    np.testing.assert_array_equal(batch.t, np.concatenate(parts))


# ----------------------------------------------------------------- holes


@pytest.fixture(scope="module")
def holed():
    x, y, z = _rough_grid(RNG_SEED + 20, nx=80, ny=70)
    z = z.copy()
    z[30:38, 40:47] = np.nan  # a block hole
    z[10, 10] = np.nan  # a single missing node
    return BathymetryMap.from_grid(x, y, z, crs="EPSG:32619"), (slice(30, 38), slice(40, 47))


def test_rays_entering_a_hole_give_nan(holed, rbs_of):
    m, (rows, cols) = holed
    rng = np.random.default_rng(RNG_SEED + 21)
    sp = m.spline
    # vertical rays over every invalid cell: NaN; over valid cells: a hit
    cy, cx = np.meshgrid(np.arange(sp.n_cells[1]), np.arange(sp.n_cells[0]), indexing="ij")
    u = rng.uniform(0.05, 0.95, (2,) + cx.shape)
    px = sp.bx[cx] + u[0] * np.diff(sp.bx)[cx]
    py = sp.by[cy] + u[1] * np.diff(sp.by)[cy]
    o = np.stack([px.ravel(), py.ravel(), np.full(px.size, 0.0)], 1)
    t = m.raycast(o, np.tile([0.0, 0.0, -1.0], (px.size, 1))).t
    valid = m.valid_cells.ravel()
    assert (~valid).sum() >= (7 + 2) * (8 + 2) + 9
    assert np.all(np.isnan(t[~valid]))
    assert np.all(np.isfinite(t[valid]))
    # slanted rays aimed at the hole from outside it: NaN whenever the track crosses an
    # invalid cell before the hit; each hit lies in a valid cell reached through valid cells
    n = 300
    target_x = rng.uniform(m.x[cols.start], m.x[cols.stop - 1], n)
    target_y = rng.uniform(m.y[rows.start], m.y[rows.stop - 1], n)
    az = rng.uniform(-np.pi, np.pi, n)
    dist = rng.uniform(20.0, 60.0, n)
    ox, oy = target_x - dist * np.cos(az), target_y - dist * np.sin(az)
    oz = -62.0 + dist * np.tan(np.radians(20.0)) + rng.uniform(0, 10, n)
    o = np.stack([ox, oy, oz], 1)
    keep = m.contains(ox, oy) & (oz > m.elevation(ox, oy))
    o = o[keep]
    d = _dirs(np.full(o.shape[0], np.radians(20.0)), az[keep])
    hits = m.raycast(o, d)
    assert np.isnan(hits.t).sum() > 50 and np.isfinite(hits.t).sum() > 20
    for r in range(o.shape[0]):
        s = np.linspace(0.0, hits.t[r] if np.isfinite(hits.t[r]) else 200.0, 4000)
        track = o[r, :2] + s[:, None] * d[r, :2]
        ok = m.contains(track[:, 0], track[:, 1])
        if np.isfinite(hits.t[r]):
            assert ok.all(), r
    # the reference sees the same holes
    _compare_with_reference(m, o, d, _holed_rbs(m), max_range=300.0,
                            min_hits=20)


def test_block_max_bounds_its_cells_and_marks_blocks_with_unusable_cells(holed):
    m, _ = holed
    cm, bm, k = m._cellmax, m._blockmax, rc.BLOCK
    ncy, ncx = cm.shape
    assert bm.shape == (-(-ncy // k), -(-ncx // k)) and bm.dtype == np.float32
    for jy in range(bm.shape[0]):
        for jx in range(bm.shape[1]):
            cells = cm[jy * k:(jy + 1) * k, jx * k:(jx + 1) * k]
            if np.isnan(cells).any():
                assert np.isnan(bm[jy, jx]), (jy, jx)
            else:
                assert bm[jy, jx] == cells.max(), (jy, jx)
    assert np.isnan(bm).sum() >= 4  # the block hole spans at least 2 x 2 blocks


def test_rays_passing_high_over_a_hole_end_there(holed):
    """The coarse walk skips only blocks of usable cells: a ray that crosses an unusable cell,
    even far above the relief, ends there (NaN) as the cell walk has it; the same ray shifted
    clear of the hole hits."""
    m, (rows, cols) = holed
    y_mid = 0.5 * (m.y[rows.start] + m.y[rows.stop - 1])
    x_hole = m.x[cols.start]
    # 8 deg down from 30-40 m above the relief, 150 m west of the hole: it crosses the
    # hole's cells ~10 m above the relief and would land 210-290 m on, past it
    o = np.array([[x_hole - 150.0, y_mid, -20.0]])
    d = _dirs(np.array([np.radians(8.0)]), np.array([0.0]))
    assert np.isnan(m.raycast(o, d).t[0])
    clear = o + np.array([[0.0, m.y[rows.stop + 8] - y_mid, 0.0]])
    assert np.isfinite(m.raycast(clear, d).t[0])


def _holed_rbs(m: BathymetryMap) -> RectBivariateSpline:
    """scipy's spline through the map's gap-filled nodes (nearest valid neighbour)."""
    finite = np.isfinite(m.z)
    idx = ndimage.distance_transform_edt(~finite, return_distances=False, return_indices=True)
    return RectBivariateSpline(m.y, m.x, m.z[idx[0], idx[1]], kx=2, ky=2, s=0)


# ----------------------------------------------------------------- Jacobian


@pytest.fixture(scope="module")
def rough_local():
    """The rough terrain in a local frame (origin 0, 0): at UTM coordinates a 1e-5 m step is
    itself rounded by ~5e-10 m (5e-5 relative), too coarse for a 1e-5 relative check."""
    x, y, z = _rough_grid(RNG_SEED)
    return BathymetryMap.from_grid(x - X0, y - Y0, z)


def test_jacobian_against_central_differences(rough_local):
    m = rough_local
    rng = np.random.default_rng(RNG_SEED + 30)
    n = 400
    o = _origins_above(m, rng, n, 5.0, 40.0)
    d = _dirs(rng.uniform(np.radians(15), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    base = m.raycast(o, d)
    h = 1e-5
    fd = np.empty((n, 3))
    smooth = np.isfinite(base.t)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        plus = m.raycast(o + e, d)
        minus = m.raycast(o - e, d)
        step = (o + e)[:, k] - (o - e)[:, k]  # the step actually taken
        fd[:, k] = (plus.t - minus.t) / step
        # away from occlusion edges: the perturbed hits stay next to the base hit
        for other in (plus, minus):
            smooth &= np.linalg.norm(other.points - base.points, axis=1) < 1e-3
    smooth &= base.cos_incidence > 0.05
    assert smooth.sum() > 0.9 * n
    J = base.jacobian[smooth]
    err = np.abs(fd[smooth] - J)
    assert np.all(err <= 1e-5 * np.linalg.norm(J, axis=1, keepdims=True)), err.max()
    # a wrong sign or a missing factor would be caught: dt/dz0 = 1/D > 0 for a downward hit
    assert np.all(J[:, 2] > 0)


def test_cos_incidence_and_hit_fields(rough):
    rng = np.random.default_rng(RNG_SEED + 31)
    n = 1000
    o = _origins_above(rough, rng, n, 1.0, 40.0)
    d = _dirs(rng.uniform(np.radians(0.5), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    hits = rough.raycast(o, d)
    hit = np.isfinite(hits.t)
    assert hit.sum() > 500 and (~hit).sum() > 0
    ci = hits.cos_incidence[hit]
    assert np.all((ci >= 0.0) & (ci <= 1.0))
    # vertical ray on a flat patch -> ~1; angle against the normal from the slope
    nrm = np.stack([-hits.slope[hit, 0], -hits.slope[hit, 1], np.ones(hit.sum())], 1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    np.testing.assert_allclose(ci, -np.sum(nrm * d[hit], axis=1), atol=1e-12)
    np.testing.assert_allclose(hits.slope[hit], rough.gradient(*hits.points[hit, :2].T),
                               atol=1e-9)
    np.testing.assert_allclose(hits.points[hit, 2],
                               rough.elevation(*hits.points[hit, :2].T), atol=1e-9)
    for field in (hits.points, hits.jacobian, hits.slope):
        assert np.all(np.isnan(field[~hit]))
    assert np.all(np.isnan(hits.cos_incidence[~hit]))
    assert hits.t.shape == (n,) and hits.jacobian.shape == (n, 3)


# ----------------------------------------------------------------- invariance


_BASE = _rough_grid(RNG_SEED + 40, nx=40, ny=36)
_BASE_MAP = BathymetryMap.from_grid(*_BASE)
_RAYS_RNG = np.random.default_rng(RNG_SEED + 41)
_RAYS_O = _origins_above(_BASE_MAP, _RAYS_RNG, 200, 2.0, 30.0, margin=10.0)
_RAYS_D = _dirs(_RAYS_RNG.uniform(np.radians(10), np.pi / 2, 200),
                _RAYS_RNG.uniform(-np.pi, np.pi, 200))
_BASE_T = _BASE_MAP.raycast(_RAYS_O, _RAYS_D).t


@settings(max_examples=30, deadline=None)
@given(dx=st.floats(-3.2e5, 5e5), dy=st.floats(-4.5e6, 5e6), dz=st.floats(-3000.0, 3000.0))
def test_translating_map_and_rays_together_leaves_t_unchanged(dx, dy, dz):
    x, y, z = _BASE
    m = BathymetryMap.from_grid(x + dx, y + dy, z + dz)
    t = m.raycast(_RAYS_O + [dx, dy, dz], _RAYS_D).t
    assert np.isfinite(_BASE_T).sum() > 150
    np.testing.assert_array_equal(np.isnan(t), np.isnan(_BASE_T))
    np.testing.assert_allclose(t, _BASE_T, rtol=0, atol=1e-6)


# ----------------------------------------------------------------- bad input


@pytest.mark.parametrize("origins, directions, match", [
    (np.zeros((4, 2)), np.ones((4, 3)), "origins must have shape"),
    (np.zeros((4, 3, 1)), np.ones((4, 3)), "origins must have shape"),
    (np.zeros((4, 3)), np.ones((4, 4)), "directions must have shape"),
    (np.zeros((4, 3)), np.ones((3, 3)), "directions has 3 rows but origins has 4"),
    (np.zeros((4, 3)), np.ones(3), "directions has 1 rows but origins has 4"),
    (np.array([[0.0, np.nan, 0.0]]), np.ones((1, 3)), "origins contains NaN"),
    (np.array([[0.0, np.inf, 0.0]]), np.ones((1, 3)), "origins contains NaN or inf"),
    (np.zeros((2, 3)), np.array([[0.0, 0.0, -1.0], [np.nan, 0.0, 1.0]]),
     "directions contains NaN"),
    (np.zeros((2, 3)), np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]),
     r"directions has zero-length rows \[1\]"),
])
def test_bad_rays_raise(rough, origins, directions, match):
    with pytest.raises(ValueError, match=match):
        rough.raycast(origins, directions)


@pytest.mark.parametrize("max_range", [0.0, -5.0, np.nan])
def test_non_positive_max_range_raises(rough, max_range):
    with pytest.raises(ValueError, match="max_range must be positive"):
        rough.raycast(np.zeros((1, 3)), [[0.0, 0.0, -1.0]], max_range=max_range)


def test_directions_are_normalised_and_single_ray_accepted(rough):
    o = np.array([rough.x[20], rough.y[20], -20.0])
    d = np.array([0.3, -0.2, -1.0])
    one = rough.raycast(o, d)
    scaled = rough.raycast(o[None], 7.5 * d[None])
    assert one.t.shape == (1,)
    np.testing.assert_allclose(one.t, scaled.t, rtol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(one.points[0] - o), one.t[0], rtol=0, atol=1e-8)


def test_raycast_unchecked_equals_raycast(rough):
    rng = np.random.default_rng(RNG_SEED + 50)
    n = 500
    o = _origins_above(rough, rng, n, 2.0, 30.0)
    d = _dirs(rng.uniform(np.radians(5), np.pi / 2, n), rng.uniform(-np.pi, np.pi, n))
    a = rough.raycast(o, d, max_range=80.0)
    b = rough.raycast_unchecked(np.ascontiguousarray(o), np.ascontiguousarray(d), 80.0)
    assert np.isfinite(a.t).sum() > 300 and np.isnan(a.t).sum() > 10
    for fa, fb in zip(a, b):  # raycast re-normalises d: equal to round-off
        np.testing.assert_array_equal(np.isnan(fa), np.isnan(fb))
        np.testing.assert_allclose(fa, fb, rtol=1e-9, atol=1e-9)
