"""The interpolating bivariate quadratic tensor-product spline of a bathymetry grid.

This is the surface of the paper's eqs (12)-(13): the spline of order 3 (degree 2 in x and
in y) through every node, the interpolant MATLAB's ``spapi`` builds and the one scipy's
``RectBivariateSpline(kx=2, ky=2, s=0)`` and ``make_interp_spline(k=2)`` build.

Knots and cells
---------------
For even degree the interior knots sit midway between nodes: nodes ``x_0 .. x_{n-1}`` give
the cell boundaries ``[x_0, (x_1+x_2)/2, (x_2+x_3)/2, ..., (x_{n-3}+x_{n-2})/2, x_{n-1}]``,
so there are ``n - 2`` cells per axis; interior cell ``i`` is centred on node ``i + 1``, the
first and last span 1.5 node spacings.  These knot cells are the paper's "sub-rectangles".

In cell ``(ix, iy)`` with lower-left corner ``(x_a, y_a)`` the surface is one biquadratic
(eq 13)::

    p(x, y) = sum_{i,j=0..2} a[i, j] (x - x_a)^(2-i) (y - y_a)^(2-j)

and ``a = Mx[ix] @ C[iy:iy+3, ix:ix+3].T @ My[iy].T`` where ``C`` is the (ny, nx) array of
B-spline coefficients and ``Mx[ix]`` (3, 3) maps the three B-splines alive in x-cell ``ix``
to the power basis ``[X^2, X, 1]``.  Storing ``C`` and the per-axis matrices instead of the
nine coefficients of every cell keeps a 4000 x 4000 map at ~0.3 GB instead of ~1.2 GB.

By the convex-hull property of B-splines the surface over a cell lies between the minimum
and the maximum of its nine coefficients ``C[iy:iy+3, ix:ix+3]``; the ray caster uses that
to skip cells the ray passes above.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

__all__ = ["QuadraticSpline", "cell_boundaries", "power_basis_matrices"]

DEGREE = 2


def cell_boundaries(nodes: np.ndarray) -> np.ndarray:
    """Boundaries of the knot cells of the quadratic interpolant through ``nodes``.

    Parameters
    ----------
    nodes : (n,) ndarray, strictly ascending node coordinates (m), n >= 3

    Returns
    -------
    (n - 1,) ndarray: ``[x_0, midpoints of (x_1, x_2) ... (x_{n-3}, x_{n-2}), x_{n-1}]``.
    """
    mids = 0.5 * (nodes[1:-2] + nodes[2:-1])
    return np.concatenate(([nodes[0]], mids, [nodes[-1]]))


def knot_vector(nodes: np.ndarray) -> np.ndarray:
    """Full clamped knot vector (n + 3,) of the degree-2 interpolant through ``nodes``."""
    b = cell_boundaries(nodes)
    return np.concatenate(([b[0]] * DEGREE, b, [b[-1]] * DEGREE))


def power_basis_matrices(nodes: np.ndarray) -> np.ndarray:
    """Per-cell matrices from B-spline coefficients to the local power basis.

    Parameters
    ----------
    nodes : (n,) ndarray, strictly ascending node coordinates (m)

    Returns
    -------
    M : (n - 2, 3, 3) ndarray.  For cell ``c`` with lower edge ``x_a``, the polynomial
        ``sum_k coef[c + k] B_{c+k}(x)`` equals ``sum_i (M[c] @ coef[c:c+3])[i] (x - x_a)^(2-i)``.
    """
    # Work relative to the first node: with UTM-sized coordinates (~4.6e6 m) the sample
    # points b + u would otherwise be rounded by ~1e-9 m while the power basis uses the
    # unrounded u, an error of up to ~1e-8 m on non-uniform axes.  Shift the knots (not the
    # nodes) so they stay exactly the knots of the interpolant; the shift itself is exact.
    nodes = np.asarray(nodes, dtype=float)
    t = knot_vector(nodes) - nodes[0]
    b = cell_boundaries(nodes) - nodes[0]
    ncell = b.size - 1
    h = np.diff(b)
    # Three interior sample points per cell (away from the ends, where the design matrix of
    # the last cell would be evaluated at the closed right end).
    frac = np.array([0.1, 0.5, 0.9])
    u = h[:, None] * frac[None, :]  # (ncell, 3) local coordinate of each sample
    pts = (b[:-1, None] + u).ravel()
    dm = BSpline.design_matrix(pts, t, DEGREE).toarray().reshape(ncell, 3, -1)
    cols = np.arange(ncell)[:, None] + np.arange(3)[None, :]  # the three live B-splines
    vals = np.take_along_axis(dm, np.broadcast_to(cols[:, None, :], (ncell, 3, 3)), axis=2)
    powers = np.stack([u**2, u, np.ones_like(u)], axis=2)  # (ncell, 3 samples, 3 powers)
    return np.linalg.solve(powers, vals)  # (ncell, 3 powers, 3 basis)


class QuadraticSpline:
    """Interpolating biquadratic tensor-product spline of a complete (finite) grid.

    Parameters
    ----------
    x : (nx,) ndarray, strictly ascending node eastings (m), nx >= 3
    y : (ny,) ndarray, strictly ascending node northings (m), ny >= 3
    z : (ny, nx) ndarray, finite node elevations (m, up)

    Attributes
    ----------
    bx, by : (nx - 1,), (ny - 1,) cell boundaries in x and y (m)
    mx, my : (nx - 2, 3, 3), (ny - 2, 3, 3) B-spline -> power basis matrices per cell
    coef : (ny, nx) B-spline coefficients ``C[iy, ix]`` (m)
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
        self.x = x
        self.y = y
        # Interpolate along x for every row, then along y for every column of coefficients.
        cx = make_interp_spline(x, z, k=DEGREE, axis=1).c  # (nx, ny)
        self.coef = np.ascontiguousarray(make_interp_spline(y, cx.T, k=DEGREE, axis=0).c)
        del cx
        self.bx = cell_boundaries(x)
        self.by = cell_boundaries(y)
        self.mx = power_basis_matrices(x)
        self.my = power_basis_matrices(y)

    @property
    def n_cells(self) -> tuple[int, int]:
        """Number of knot cells (ncx, ncy)."""
        return self.bx.size - 1, self.by.size - 1

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices (ix, iy) holding points (x, y); points on the map edge go inward.

        Points outside the map get indices clipped to the edge cells: callers mask them.
        """
        ncx, ncy = self.n_cells
        ix = np.clip(np.searchsorted(self.bx, x, side="right") - 1, 0, ncx - 1)
        iy = np.clip(np.searchsorted(self.by, y, side="right") - 1, 0, ncy - 1)
        return ix, iy

    def cell_coefficients(self, ix, iy) -> np.ndarray:
        """Biquadratic coefficients of eq (13) for cells (ix, iy).

        Parameters
        ----------
        ix, iy : int or integer arrays of one shape S, cell indices

        Returns
        -------
        a : S + (3, 3) ndarray; ``a[..., i, j]`` multiplies ``(x - x_a)^(2-i) (y - y_a)^(2-j)``
            with ``(x_a, y_a) = (bx[ix], by[iy])`` the cell's lower-left corner.
        """
        ix = np.asarray(ix)
        iy = np.asarray(iy)
        k = np.arange(3)
        sub = self.coef[iy[..., None, None] + k[:, None], ix[..., None, None] + k[None, :]]
        # sub[..., q, p] = C[iy+q, ix+p];  a = Mx @ sub^T @ My^T
        return np.einsum("...ip,...qp,...jq->...ij", self.mx[ix], sub, self.my[iy])

    def evaluate(self, x: np.ndarray, y: np.ndarray, dx: int = 0, dy: int = 0) -> np.ndarray:
        """Spline value (or a partial derivative of order dx, dy <= 2) at points (x, y).

        No masking: points outside the map are extrapolated from the edge cells.
        """
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        ix, iy = self.cell_index(x, y)
        a = self.cell_coefficients(ix, iy)
        X = x - self.bx[ix]
        Y = y - self.by[iy]
        px = _power_row(X, dx)
        py = _power_row(Y, dy)
        return np.einsum("...i,...ij,...j->...", px, a, py)


def _power_row(u: np.ndarray, order: int) -> np.ndarray:
    """(..., 3) row of d^order/du^order of [u^2, u, 1]."""
    one = np.ones_like(u)
    zero = np.zeros_like(u)
    if order == 0:
        return np.stack([u * u, u, one], axis=-1)
    if order == 1:
        return np.stack([2.0 * u, one, zero], axis=-1)
    if order == 2:
        return np.stack([2.0 * one, zero, zero], axis=-1)
    return np.stack([zero, zero, zero], axis=-1)
