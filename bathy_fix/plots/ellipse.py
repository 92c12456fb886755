"""A covariance's error ellipse on a map figure."""

from __future__ import annotations

import math

from ..core.estimator import error_ellipse

__all__ = ["draw_ellipse"]


def draw_ellipse(ax, center, cov2, k: float = 2.0, **kw) -> None:
    """Draw the k-sigma ellipse of the horizontal covariance ``cov2`` ((2, 2) or larger, m^2;
    its x, y block) centred at ``center`` (x, y) on ``ax``, unfilled; ``kw`` go to
    :class:`matplotlib.patches.Ellipse` (colour, line width, ...)."""
    from matplotlib.patches import Ellipse

    major, minor, angle = error_ellipse(cov2, k)
    ax.add_patch(Ellipse(center, 2 * major, 2 * minor, angle=math.degrees(angle), fill=False,
                         **kw))
