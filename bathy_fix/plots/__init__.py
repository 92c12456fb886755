"""Figures of maps and fixes (matplotlib, Agg backend, no display needed).

:mod:`~bathy_fix.plots.relief` draws the shaded relief of a bathymetry map that every map
figure sits on; :mod:`~bathy_fix.plots.ellipse` a covariance's error ellipse;
:mod:`~bathy_fix.plots.infomap` the fix-ability maps and route evaluations of
``bathy_fix infomap``; :mod:`~bathy_fix.plots.fleet` a batch replay's ``fleet.png``.
matplotlib is imported when a figure is drawn, not on import.
"""
