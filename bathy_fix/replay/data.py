"""What a replay is asked to do (:class:`ReplayOptions`) and what it produced
(:class:`ReplayData`, the input of the summary and the report)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ReplayData", "ReplayOptions"]


@dataclass
class ReplayOptions:
    """How to replay.

    Attributes
    ----------
    params : FixNodeParams (:mod:`bathy_fix.interfaces.params.fix_node`); None = defaults
    ekf_params : EkfNodeParams (:mod:`bathy_fix.interfaces.params.ekf_node`); None =
        defaults
    ekf : run the EKF and write /odometry/filtered
    truth_topic : ground-truth nav_msgs/Odometry (simulated bags); '' = none
    bmap : a BathymetryMap to use instead of loading ``params.map_path``
    jobs : worker processes for the pings (1 = in process; 0 = auto,
        :func:`bathy_fix.replay.workers.auto_jobs`: the idle CPUs, at most 4, for bags of at
        least AUTO_JOBS_MIN_PINGS pings, else 1); a closed loop
        (:func:`bathy_fix.replay.topics.is_closed_loop`) always runs in process
    progress : tqdm progress bar on stderr
    write_bag, write_report : produce OUT/bag and OUT/report.png
    storage : output bag storage ("mcap" / "sqlite3"); None = as the input
    replace_bag : replace an OUT/bag that is not an earlier replay's output (``--force``)
    params_files, ekf_params_files : the parameter files ``params`` / ``ekf_params`` were
        read from, in layering order (recorded in summary.json and report.png)
    """

    params: Any = None
    ekf_params: Any = None
    ekf: bool = True
    truth_topic: str = "/ground_truth/odom"
    bmap: Any = None
    jobs: int = 1
    progress: bool = True
    write_bag: bool = True
    write_report: bool = True
    storage: str | None = None
    replace_bag: bool = False
    params_files: tuple = ()
    ekf_params_files: tuple = ()


@dataclass
class ReplayData:
    """Everything a replay produced, for the summary and the report (arrays in SI units).

    Attributes
    ----------
    outcomes : list of PingOutcome, in bag order
    ins : (N, 1 + 3 + 2) t, position, horizontal variances (x, y) of the INS
    truth : (M, 4) t, position of the ground truth (empty without truth)
    ekf : (K, 1 + 3 + 9) t, position, position covariance (row-major) of the EKF outputs
    ekf_diagnostics : dict or None, :meth:`EkfRunner.diagnostics`
    pipeline_counters : dict, :meth:`FixPipeline.counters` (merged over workers)
    messages : Counter topic -> messages read
    stamp_backwards : Counter topic -> header stamps older than the previous on that topic
    bad_messages : Counter role -> messages that did not convert
    warnings : list of str
    closed_loop : bool, the fixes' prior was the EKF's output
        (:func:`bathy_fix.replay.topics.is_closed_loop`)
    scan_intensities : the fix node's ``scan_intensities`` as used ('auto' resolved)
    scan_intensities_declared : what the bag's metadata declares them to be, or None
    ekf_params : the EKF's parameters; params_files, ekf_params_files : the files of both
    truncated : str or None
    interrupted : the signal that stopped the replay ("SIGINT", "SIGTERM"), or None
    written : the output paths written, in order
    output_errors : why an output could not be written (a failed report, a full disk)
    wall : dict stage -> seconds
    workers : per worker process (``jobs > 1``), in the order they finished: pings matched,
        busy_s (matching them), cpu_s and pass_s (CPU and wall s of its pass), ready_s and
        done_s (s after the launch): :func:`bathy_fix.replay.workers.parallel_outcomes`
    bag_span : (start, end) s of the log times read
    """

    outcomes: list = field(default_factory=list)
    ins: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    ekf: np.ndarray = field(default_factory=lambda: np.zeros((0, 13)))
    ekf_diagnostics: dict | None = None
    pipeline_counters: dict = field(default_factory=dict)
    messages: Counter = field(default_factory=Counter)
    stamp_backwards: Counter = field(default_factory=Counter)
    bad_messages: Counter = field(default_factory=Counter)
    warnings: list = field(default_factory=list)
    truncated: str | None = None
    interrupted: str | None = None
    written: list = field(default_factory=list)
    output_errors: list = field(default_factory=list)
    wall: dict = field(default_factory=dict)
    workers: list = field(default_factory=list)
    bag_span: tuple = (math.nan, math.nan)
    bag_path: str = ""
    map_source: str = ""
    map_bounds: tuple = ()
    params: Any = None
    ekf_params: Any = None
    params_files: tuple = ()
    ekf_params_files: tuple = ()
    jobs: int = 1
    closed_loop: bool = False
    scan_intensities: str = "ignore"
    scan_intensities_declared: str | None = None
