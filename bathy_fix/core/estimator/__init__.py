"""Maximum-likelihood position fix from one ping, and its Cramér-Rao bound (eqs 16-25).

Model
-----
A ping is B rays (sonar beams, the DVL altitude as a ray straight down, ...) with map-frame
offsets from the vehicle position and unit directions, measured ranges ``d_i`` and standard
deviations ``sigma_i``; optionally a direct measurement of z (depth sensor).  For a vehicle
position ``p`` the predicted ranges ``t_i(p)`` come from the exact ray caster, and

* Gaussian: ``L = -sum (d_i - t_i)^2 / (2 sigma_i^2)``, Fisher weight ``1/sigma_i^2``;
* Laplace (the paper's L1): ``L = -sum |d_i - t_i| / b_i``, ``b_i = sigma_i / sqrt(2)``,
  Fisher weight ``1/b_i^2 = 2/sigma_i^2``.

The Fisher information is ``J = sum w_i grad t_i grad t_i^T`` and the CRLB is ``J^-1``.

The estimator
-------------
1. **Search** (when a prior covariance is given): a lattice over the prior's uncertainty
   ellipse (default 3 sigma) in x, y; each candidate's z comes from the DVL altitude (or the
   depth measurement, or the prior); the likelihood of every candidate is evaluated in
   batched ray casts, coarse to fine over the beams (every candidate on a few beams, the best
   quarter on all), with each beam's contribution capped so that occlusion jumps do not
   veto the right place.  The best few well-separated candidates are climbed briefly (also
   without the rays grossly out at the start, where there are such: one gross outlier can
   drag a climb off its basin) and the best three refined.
2. **Refinement**: Levenberg-Marquardt on the analytic Jacobian (Gauss-Newton steps; for
   Laplace, iteratively reweighted), or the paper's Polak-Ribière conjugate gradient
   (``method="cg"``), or the paper's z-grid variant (x, y refined at each of a set of fixed z).
   Beams beyond ``outlier_sigma`` are then dropped and the fit repeated.
3. **Polish**: probes at 1/2 and 1 sigma along the bound's principal axes and a micro-lattice
   of radius ``polish_radius`` (at least 5 bound sigmas) around the answer; a better probe
   restarts the refinement (occlusion edges make L jagged, with local maxima a climb cannot
   leave).  Rays dropped as outliers still count in that comparison, at least the floor each.
   The final round's 1/2-sigma probes give the whitened Hessian, its micro-lattice the
   nearby rivals.
4. **Reweighting** (pings with a noise model, ``Ping.range_cv``: every ping
   :func:`ping_from_beams` builds): the answer moves by the effect of taking each sonar
   sigma at the range *predicted* there instead of the measured one (one Newton step), and
   the bound is taken at the moved answer with those sigmas.  With ``sigma = cv * d`` from
   the measurement the weights follow the noise (a short range gets a small sigma, a large
   weight): the Gaussian estimate then behaves as if every range were ``2 cv^2`` (0.5 %)
   short, which at the paper's cv put z 0.06 m (0.3 sigma) low and, fused at 10 Hz, made the
   EKF overconfident.  The search and the judgement (step 5, and the residuals reported)
   keep the measured sigmas at the measured-sigma maximum: their scores must not move with
   the position they compare.  A noise-free ping is unchanged (predicted = measured).
5. **Judgement**: enough usable beams; the bound observable (horizontal
   1-sigma below ``max_horizontal_sigma``); residuals consistent with the noise model
   (chi-square / gamma test); converged to a local maximum (whitened Hessian of L concave
   along every principal axis); no competing maximum with comparable posterior odds, neither
   among the search's other maxima nor next to the fix outside its own 99.9 % gate.
   ``Fix.ok`` only when all hold.

The batches (the lattice, each polish round's probes) and the independent climbs run on
``FixConfig.threads`` threads; the fix is the same, bit for bit, for every thread count.

The covariance reported is the CRLB at the estimate; when the information is singular it is
regularised to stay finite (``UNOBSERVABLE_SIGMA``) and the fix is not ok.

Layout
------
The names above are this package's; its modules hold one part each and are not an API of
their own: ``ping`` (:class:`Ping`, :func:`ping_from_beams`), ``config``
(:class:`FixConfig`), ``problem`` (one ping's likelihood on one map), ``refine`` (the climbs,
outliers, the reweighting), ``search`` (step 1), ``polish`` (step 3), ``scale`` (the range
scale's 4-D fit, ``FixConfig.estimate_range_scale``, design §3.8), ``bound``
(:func:`crlb` and the figures drawn from it), ``judge`` (step 5, :data:`STATUSES`) and
``fix`` (:func:`estimate_fix`, :class:`Fix`).
"""

from __future__ import annotations

from .bound import (UNOBSERVABLE_SIGMA, cep, cep_from_axes, correlated_information, crlb,
                    crlb_correlated, error_ellipse, fisher_information, window_covariance)
from .config import FixConfig
from .fix import Fix, estimate_fix
from .judge import STATUSES
from .ping import DVL, SONAR, Ping, ping_from_beams, range_sigmas

# private helpers that the tests exercise directly (explicit re-exports, not in __all__)
from .polish import _polish_ring as _polish_ring
from .polish import _ring_radius as _ring_radius
from .search import _lattice as _lattice

__all__ = [
    "DVL",
    "SONAR",
    "STATUSES",
    "UNOBSERVABLE_SIGMA",
    "Fix",
    "FixConfig",
    "Ping",
    "cep",
    "cep_from_axes",
    "correlated_information",
    "crlb",
    "crlb_correlated",
    "error_ellipse",
    "estimate_fix",
    "fisher_information",
    "ping_from_beams",
    "range_sigmas",
    "window_covariance",
]
