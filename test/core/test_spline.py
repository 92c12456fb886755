"""Tests of bathy_fix.core.spline: the quadratic interpolant, its knot cells and coefficients.

The reference is scipy's FITPACK ``RectBivariateSpline(y, x, z, kx=2, ky=2, s=0)``, an
implementation independent of ours (B-spline coefficients by ``make_interp_spline``, then the
per-cell power-basis matrices).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import RectBivariateSpline

from bathy_fix.core.spline import (QuadraticSpline, cell_boundaries, knot_vector,
                                   power_basis_matrices)

RNG_SEED = 20070930
TOL = 1e-9  # m (and m/m for slopes)


def _axis(rng: np.random.Generator, n: int, spacing: float, uniform: bool,
          start: float = 0.0) -> np.ndarray:
    if uniform:
        return start + spacing * np.arange(n)
    steps = spacing * rng.uniform(0.4, 1.6, n - 1)
    return start + np.concatenate(([0.0], np.cumsum(steps)))


def _grid(rng: np.random.Generator, nx: int, ny: int, uniform: bool):
    x = _axis(rng, nx, 5.0, uniform, start=rng.uniform(3e5, 4e5))
    y = _axis(rng, ny, 5.0, uniform, start=rng.uniform(4.5e6, 4.7e6))
    z = -40.0 + 10.0 * rng.standard_normal((ny, nx))  # rough: node to node noise
    return x, y, z


def _points(rng: np.random.Generator, x: np.ndarray, y: np.ndarray, n: int):
    return rng.uniform(x[0], x[-1], n), rng.uniform(y[0], y[-1], n)


GRIDS = [
    pytest.param(3, 3, True, id="3x3-smallest"),
    pytest.param(20, 20, True, id="square-uniform"),
    pytest.param(31, 12, True, id="nonsquare-uniform"),
    pytest.param(9, 27, False, id="nonsquare-nonuniform"),
    pytest.param(25, 25, False, id="square-nonuniform"),
    pytest.param(4, 40, False, id="thin-nonuniform"),
]


# ----------------------------------------------------------------- knots and cells


def test_cell_boundaries_are_the_midpoint_knots():
    nodes = np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0])
    np.testing.assert_array_equal(cell_boundaries(nodes), [0.0, 7.5, 12.5, 17.5, 25.0])
    kv = knot_vector(nodes)
    np.testing.assert_array_equal(kv, [0, 0, 0, 7.5, 12.5, 17.5, 25, 25, 25])
    # 3 nodes -> one cell spanning the whole axis
    np.testing.assert_array_equal(cell_boundaries(np.array([1.0, 2.0, 4.0])), [1.0, 4.0])


def test_knots_match_fitpack():
    rng = np.random.default_rng(RNG_SEED)
    x, y, z = _grid(rng, 14, 9, uniform=False)
    rbs = RectBivariateSpline(y, x, z, kx=2, ky=2, s=0)
    ty, tx = rbs.get_knots()
    np.testing.assert_allclose(tx, knot_vector(x), rtol=0, atol=1e-9)
    np.testing.assert_allclose(ty, knot_vector(y), rtol=0, atol=1e-9)


def test_power_basis_matrices_shape_and_partition_of_unity():
    rng = np.random.default_rng(RNG_SEED)
    nodes = _axis(rng, 11, 5.0, uniform=False)
    M = power_basis_matrices(nodes)
    assert M.shape == (nodes.size - 2, 3, 3)
    # B-splines sum to one: M @ [1, 1, 1] is the constant polynomial 1 = [0, 0, 1].
    np.testing.assert_allclose(M @ np.ones(3), np.broadcast_to([0.0, 0.0, 1.0], (9, 3)),
                               atol=1e-12)


# ----------------------------------------------------------------- against FITPACK


@pytest.mark.parametrize("nx, ny, uniform", GRIDS)
def test_values_and_slopes_equal_rect_bivariate_spline(nx, ny, uniform):
    rng = np.random.default_rng([RNG_SEED, nx, ny, uniform])
    x, y, z = _grid(rng, nx, ny, uniform)
    sp = QuadraticSpline(x, y, z)
    rbs = RectBivariateSpline(y, x, z, kx=2, ky=2, s=0)
    px, py = _points(rng, x, y, 4000)
    # include the map corners, edges and every knot-cell boundary
    bx, by = np.meshgrid(sp.bx, sp.by)
    px = np.concatenate([px, bx.ravel()])
    py = np.concatenate([py, by.ravel()])
    np.testing.assert_allclose(sp.evaluate(px, py), rbs.ev(py, px), rtol=0, atol=TOL)
    # RectBivariateSpline's first axis is y: its dy is our d/dx
    np.testing.assert_allclose(sp.evaluate(px, py, dx=1), rbs.ev(py, px, dy=1),
                               rtol=0, atol=TOL)
    np.testing.assert_allclose(sp.evaluate(px, py, dy=1), rbs.ev(py, px, dx=1),
                               rtol=0, atol=TOL)
    np.testing.assert_allclose(sp.evaluate(px, py, dx=1, dy=1), rbs.ev(py, px, dx=1, dy=1),
                               rtol=0, atol=1e-8)


@settings(max_examples=25, deadline=None)
@given(nx=st.integers(3, 30), ny=st.integers(3, 30), uniform=st.booleans(),
       seed=st.integers(0, 2**32 - 1))
def test_equals_rect_bivariate_spline_property(nx, ny, uniform, seed):
    rng = np.random.default_rng(seed)
    x, y, z = _grid(rng, nx, ny, uniform)
    sp = QuadraticSpline(x, y, z)
    rbs = RectBivariateSpline(y, x, z, kx=2, ky=2, s=0)
    px, py = _points(rng, x, y, 500)
    np.testing.assert_allclose(sp.evaluate(px, py), rbs.ev(py, px), rtol=0, atol=TOL)
    np.testing.assert_allclose(sp.evaluate(px, py, dx=1), rbs.ev(py, px, dy=1),
                               rtol=0, atol=TOL)
    np.testing.assert_allclose(sp.evaluate(px, py, dy=1), rbs.ev(py, px, dx=1),
                               rtol=0, atol=TOL)


@pytest.mark.parametrize("nx, ny, uniform", GRIDS)
def test_passes_through_every_node(nx, ny, uniform):
    rng = np.random.default_rng([RNG_SEED, 7, nx, ny, uniform])
    x, y, z = _grid(rng, nx, ny, uniform)
    sp = QuadraticSpline(x, y, z)
    gx, gy = np.meshgrid(x, y)
    np.testing.assert_allclose(sp.evaluate(gx, gy), z, rtol=0, atol=TOL)


# ----------------------------------------------------------------- per-cell coefficients


@pytest.mark.parametrize("nx, ny, uniform", GRIDS)
def test_cell_coefficients_reproduce_the_spline_in_every_cell(nx, ny, uniform):
    rng = np.random.default_rng([RNG_SEED, 11, nx, ny, uniform])
    x, y, z = _grid(rng, nx, ny, uniform)
    sp = QuadraticSpline(x, y, z)
    rbs = RectBivariateSpline(y, x, z, kx=2, ky=2, s=0)
    ncx, ncy = sp.n_cells
    assert (ncx, ncy) == (nx - 2, ny - 2)
    ix, iy = np.meshgrid(np.arange(ncx), np.arange(ncy))
    ix = np.repeat(ix.ravel(), 20)
    iy = np.repeat(iy.ravel(), 20)
    # 20 points per cell, including its closed edges (u in [0, 1])
    ux = rng.uniform(0.0, 1.0, ix.size)
    uy = rng.uniform(0.0, 1.0, iy.size)
    ux[::20] = 0.0
    uy[1::20] = 1.0
    px = sp.bx[ix] + ux * (sp.bx[ix + 1] - sp.bx[ix])
    py = sp.by[iy] + uy * (sp.by[iy + 1] - sp.by[iy])
    a = sp.cell_coefficients(ix, iy)
    assert a.shape == ix.shape + (3, 3)
    X = px - sp.bx[ix]
    Y = py - sp.by[iy]
    powx = np.stack([X**2, X, np.ones_like(X)], -1)
    powy = np.stack([Y**2, Y, np.ones_like(Y)], -1)
    p = np.einsum("ni,nij,nj->n", powx, a, powy)
    np.testing.assert_allclose(p, rbs.ev(py, px), rtol=0, atol=TOL)
    # scalar indices give one (3, 3) block
    assert sp.cell_coefficients(0, 0).shape == (3, 3)


def test_cell_index_maps_points_to_their_cell():
    rng = np.random.default_rng(RNG_SEED)
    x, y, z = _grid(rng, 12, 8, uniform=False)
    sp = QuadraticSpline(x, y, z)
    px, py = _points(rng, x, y, 1000)
    ix, iy = sp.cell_index(px, py)
    assert np.all((sp.bx[ix] <= px) & (px <= sp.bx[ix + 1]))
    assert np.all((sp.by[iy] <= py) & (py <= sp.by[iy + 1]))
    # the far map edge belongs to the last cell
    ix, iy = sp.cell_index(np.array([x[-1]]), np.array([y[-1]]))
    assert (ix[0], iy[0]) == (sp.n_cells[0] - 1, sp.n_cells[1] - 1)


# ----------------------------------------------------------------- polynomial exactness


def _biquadratic(c: np.ndarray, x, y):
    """sum_{i,j<=2} c[i, j] x^i y^j (a full tensor biquadratic, x^2 y^2 included)."""
    return sum(c[i, j] * x**i * y**j for i in range(3) for j in range(3))


@pytest.mark.parametrize("uniform", [True, False])
def test_reproduces_any_biquadratic_exactly(uniform):
    rng = np.random.default_rng([RNG_SEED, 3, uniform])
    x = _axis(rng, 17, 5.0, uniform, start=-40.0)
    y = _axis(rng, 23, 5.0, uniform, start=-55.0)
    c = rng.normal(size=(3, 3)) * np.array([[1.0, 1e-2, 1e-4]]).T * np.array([1.0, 1e-2, 1e-4])
    gx, gy = np.meshgrid(x, y)
    sp = QuadraticSpline(x, y, _biquadratic(c, gx, gy))
    px, py = _points(rng, x, y, 3000)
    np.testing.assert_allclose(sp.evaluate(px, py), _biquadratic(c, px, py), rtol=0, atol=TOL)
    dzdx = sum(i * c[i, j] * px ** (i - 1) * py**j for i in range(1, 3) for j in range(3))
    dzdy = sum(j * c[i, j] * px**i * py ** (j - 1) for i in range(3) for j in range(1, 3))
    np.testing.assert_allclose(sp.evaluate(px, py, dx=1), dzdx, rtol=0, atol=TOL)
    np.testing.assert_allclose(sp.evaluate(px, py, dy=1), dzdy, rtol=0, atol=TOL)
    np.testing.assert_allclose(sp.evaluate(px, py, dx=2), 2 * (c[2, 0] + c[2, 1] * py
                                                               + c[2, 2] * py**2),
                               rtol=0, atol=1e-8)


def test_does_not_reproduce_a_cubic():
    """Control: a cubic is outside the spline space, so the exactness test above can fail."""
    x = np.arange(15) * 5.0
    y = np.arange(11) * 5.0
    gx, gy = np.meshgrid(x, y)
    sp = QuadraticSpline(x, y, 1e-3 * gx**3)
    px = np.linspace(1.0, 69.0, 301)
    err = np.abs(sp.evaluate(px, np.full_like(px, 20.0)) - 1e-3 * px**3)
    assert err.max() > 1e-3
