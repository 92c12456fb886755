"""Offline replay: run the fix node's per-ping code (and the EKF node's filter) over a rosbag2.

``bathy_fix replay BAG --out OUT`` (:func:`replay`) reads any rosbag2 with the topics of
design §7 -- from ``bathy_fix simulate`` or recorded with ``ros2 bag record`` -- and feeds its
messages in log-time order to exactly what the nodes run:

* :class:`bathy_fix.core.pipeline.FixPipeline` (configured by the ``fix_node`` parameters,
  :mod:`bathy_fix.interfaces.params.fix_node`), each message read and dispatched by
  :class:`bathy_fix.interfaces.feed.SensorFeed` as in ``fix_node`` (frame checks, DVL
  status, malformed scans rejected and counted);
* :class:`bathy_fix.core.ekf_runner.EkfRunner` (the ``ekf_node`` parameters,
  :mod:`bathy_fix.interfaces.params.ekf_node`), fed the INS odometry, every ok fix at its
  ping stamp, and the depth topic when ``depth_topic`` is set.

Outputs in OUT: ``bag/`` (every input topic copied, plus ``/bathy_fix/fix``
PoseWithCovarianceStamped and ``/odometry/filtered`` Odometry, the messages the nodes send:
:mod:`bathy_fix.interfaces.messages.outgoing`; same storage as the input), ``summary.json``
(:func:`~bathy_fix.replay.summary.summarize`) and ``report.png``
(:mod:`bathy_fix.replay.report`).  Whatever could be processed is written even when reading
stops early (a truncated bag) or is interrupted: SIGINT or SIGTERM, with any number of jobs,
stop the replay between two messages, the bag is closed and the summary says
``"status": "interrupted"`` (:mod:`~bathy_fix.replay.stop`).  Nothing is half written under
its final name (:mod:`~bathy_fix.replay.outputs`): the bag is staged in
``OUT/bag.partial/bag`` and moved to ``OUT/bag`` when closed (a killed replay leaves the
previous ``OUT/bag``), the summary and the report are renamed into place once written, and
an input under ``OUT/bag`` is refused.  A replay's output bag is recognised as such
(:data:`REPLAY_MARKER`): its fix and filter topics, like any input on those topics, are
dropped, never copied beside the new ones.

Look-ahead (:mod:`bathy_fix.replay.passes`): replay holds each ping, in bag order, until
:meth:`FixPipeline.ping_ready` says so at the bag's log time, by fix_node's rule
(:mod:`bathy_fix.core.pipeline`, "Time alignment"; ``sync_rule``, ``sync_timeout``) with
the ping's log time as its arrival and each DVL message's log time as the sample's: a
stream is waited for while a later sample can still change the match (a DVL altitude
written after its scan, the INS sample after the stamp when the ping lies beyond
``ins_max_extrapolation`` of the newest, the EKF state after it in closed loop), and never
longer than ``sync_timeout`` after the ping was logged.  The rule depends on the stamps,
the log times and the samples only, not on the arrival order between topics.  (Stamps far
behind the log times, from another clock, make every ping due at once: it is then matched
on arrival, with the samples logged before it.)

Closed loop (:func:`~bathy_fix.replay.topics.is_closed_loop`: fix_node's ``prior_topic``, or
in the older form its ``ins_topic``, is the EKF's ``odom_topic``): every state the inline EKF
publishes is fed to the pipeline as the Odometry fix_node would receive on that topic, so
each fix's prior is the filter's posterior; the look-ahead then holds a ping until a state at
or after its stamp exists, and its fix is fused at its stamp.  With ``prior_topic`` the
attitude and motion come from the bag's INS (``ins_topic``).  Pings depend on the fixes
before them: one job.

Parallel replay (``jobs > 1``, :mod:`bathy_fix.replay.workers`): worker processes match the
pings and send each outcome as it is known, the main process makes the sequential pass with
their outcomes (interrupted: up to the first ping without one); the outcomes equal a single
pipeline's.  ``jobs`` is capped at the usable CPUs (:func:`~bathy_fix.replay.workers.
cap_jobs`).

==================================  ===========================================================
module                              what
==================================  ===========================================================
:mod:`~bathy_fix.replay.run`        :func:`replay`, the sequential pass (:class:`ReplayRun`)
:mod:`~bathy_fix.replay.passes`     the loop, the look-ahead and the one dispatch table
                                    (role -> handler) every pass uses
:mod:`~bathy_fix.replay.workers`    the parallel pings
:mod:`~bathy_fix.replay.topics`     which topic plays which role; closed loop
:mod:`~bathy_fix.replay.data`       :class:`ReplayOptions`, :class:`ReplayData`
:mod:`~bathy_fix.replay.summary`    ``summary.json`` and the printed table
:mod:`~bathy_fix.replay.report`     ``report.png``
:mod:`~bathy_fix.replay.outputs`    output checks, atomic writes, the staged bag
:mod:`~bathy_fix.replay.stop`       SIGINT / SIGTERM: stop between two messages
:mod:`~bathy_fix.replay.fleet`      many bags as one batch (in process or on Dask): each
                                    bag's outputs, ``fleet.csv`` / ``.json``, ``fleet.png``
==================================  ===========================================================
"""

from __future__ import annotations

from .data import ReplayData, ReplayOptions
from .run import REPLAY_MARKER, ReplayRun, is_replay_output, replay
from .topics import is_closed_loop, replay_roles, required_topics, topic_roles
from .workers import AUTO_JOBS_MIN_PINGS, auto_jobs

__all__ = ["AUTO_JOBS_MIN_PINGS", "REPLAY_MARKER", "ReplayData", "ReplayOptions", "ReplayRun",
           "auto_jobs", "is_closed_loop", "is_replay_output", "replay", "replay_roles",
           "required_topics", "topic_roles"]
