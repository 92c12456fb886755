"""The topics of a replay: which topic plays which role, and whether the loop is closed.

A *role* is what a topic's messages are for: the fix pipeline's inputs (``sonar``, ``ins``,
``dvl``, ``imu``, ``prior``), the EKF's (``ekf_ins``, ``depth``) and the ground truth
(``truth``).  One topic may play several roles (``/ins/odom`` is both the pipeline's and the
EKF's INS).  The topic names are the nodes' parameters, so a replay reads the topics the
nodes would subscribe to.  A bag records absolute names, and the nodes' defaults are
relative (``sonar/scan``, so that ``__ns`` moves a vehicle's stack): replay resolves them as
a node in the root namespace '/' does (``/sonar/scan``; ``bathy_fix.replay.run`` applies
``with_absolute_topics('/')`` to both nodes' parameters), and names compare resolved.
"""

from __future__ import annotations

from typing import Any

from ..errors import BagError, ConfigError
from ..interfaces.messages.outgoing import IMU, LASER_SCAN, ODOMETRY, POINT_CLOUD2, \
    POSE_COV_STAMPED, RANGE, SONAR_DETECTIONS
from ..interfaces.params.fix_node import check_closed_loop
from ..interfaces.params.table import resolve_name

__all__ = ["check_topics", "is_closed_loop", "loop_role", "replay_roles", "required_topics",
           "topic_roles"]

#: role -> (topic, message type, required): what :func:`replay_roles` returns
Roles = dict[str, tuple[str, str, bool]]

def required_topics(params, truth_topic: str = "") -> Roles:
    """role -> (topic, message type, required) for a replay with ``params`` (topic names
    resolved in '/', as a bag records them)."""
    roles: Roles = {}
    if params.sonar_input == "points":
        roles["sonar"] = (resolve_name(params.points_topic), POINT_CLOUD2, True)
    elif params.sonar_input == "detections":
        roles["sonar"] = (resolve_name(params.detections_topic), SONAR_DETECTIONS, True)
    else:
        roles["sonar"] = (resolve_name(params.scan_topic), LASER_SCAN, True)
    roles["ins"] = (resolve_name(params.ins_topic), ODOMETRY, True)
    roles["dvl"] = (resolve_name(params.dvl_topic), RANGE, bool(params.require_dvl))
    if params.imu_topic:
        roles["imu"] = (resolve_name(params.imu_topic), IMU, True)
    if params.prior_topic:
        roles["prior"] = (resolve_name(params.prior_topic), ODOMETRY, True)
    if truth_topic:
        roles["truth"] = (truth_topic, ODOMETRY, False)
    return roles


def topic_roles(roles: Roles) -> dict[str, tuple[str, ...]]:
    """topic -> the roles its messages play (one topic may feed several: /ins/odom is both
    the fix pipeline's INS and the EKF's)."""
    out: dict[str, tuple[str, ...]] = {}
    for role, (topic, _, _) in roles.items():
        out[topic] = out.get(topic, ()) + (role,)
    return out


def is_closed_loop(params, ekf_params) -> bool:
    """True when the fix node's prior is the EKF's output (``prior_topic``, or in the older
    form ``ins_topic``, equal to its ``odom_topic``): the prior of every fix is then the
    filter's posterior, as on a vehicle where fix_node subscribes to ekf_node's
    ``/odometry/filtered``."""
    odom = resolve_name(ekf_params.odom_topic)
    return odom in (resolve_name(params.prior_topic), resolve_name(params.ins_topic))


def loop_role(params, ekf_params) -> str:
    """The pipeline role the EKF's output feeds in closed loop: 'prior' or (older) 'ins'."""
    return ("prior" if resolve_name(params.prior_topic) == resolve_name(ekf_params.odom_topic)
            else "ins")


def replay_roles(params, ekf_params, ekf: bool, truth_topic: str = ""
                 ) -> Roles:
    """role -> (topic, type, required) of a replay: the fix pipeline's inputs
    (:func:`required_topics`) plus the EKF's INS input (role ``ekf_ins``) and depth.

    Closed loop (:func:`is_closed_loop`): the pipeline's ``prior`` role (older form: its
    ``ins`` role) is not read from the bag (the replay's own EKF output feeds it); with
    ``prior_topic`` the bag needs only ``ins_topic`` (the INS), the sonar and the DVL.

    Raises
    ------
    ConfigError
        Closed loop without the EKF; the older form without ``imu_topic``.
    """
    roles = required_topics(params, truth_topic)
    if is_closed_loop(params, ekf_params):
        role = loop_role(params, ekf_params)
        topic = roles[role][0]
        if role == "ins" and params.prior_topic:
            raise ConfigError(f"fix_node ins_topic {topic!r} is the EKF's output while "
                              f"prior_topic {params.prior_topic!r} gives the prior: ins_topic "
                              "must be the INS (its attitude and motion)")
        if not ekf:
            raise ConfigError(f"fix_node {role}_topic {topic!r} is the EKF's output (closed "
                              f"loop): the replay needs the EKF (drop --no-ekf) or a "
                              f"{role.upper()} topic in the bag")
        check_closed_loop(params)
        del roles[role]
    if ekf:
        roles["ekf_ins"] = (resolve_name(ekf_params.ins_topic), ODOMETRY, True)
        if ekf_params.depth_topic:
            roles["depth"] = (resolve_name(ekf_params.depth_topic), POSE_COV_STAMPED, False)
    return roles


def check_topics(reader: Any, roles: Roles) -> list[str]:
    """Raise BagError for missing required topics or wrong types; warnings for the rest."""
    missing, wrong, notes = [], [], []
    seen = set()
    for role, (topic, mtype, req) in roles.items():
        if topic in seen:  # one topic, several roles: report it once
            continue
        seen.add(topic)
        t = reader.topics.get(topic)
        if t is None:
            if req:
                missing.append(f"{topic} ({mtype}, {role})")
            elif role != "truth":
                notes.append(f"optional topic {topic} ({role}) is not in the bag")
            continue
        if t.msgtype != mtype:
            wrong.append(f"{topic} has type {t.msgtype}, the {role} input needs {mtype}")
        elif t.count == 0:
            (missing if req else notes).append(f"{topic} ({mtype}, {role}) has no messages")
    if missing or wrong:
        parts = []
        if missing:
            parts.append("missing topics: " + "; ".join(missing))
        if wrong:
            parts.append("unsupported message types: " + "; ".join(wrong))
        raise BagError(f"{reader.path}: cannot replay: {'. '.join(parts)}. The bag has: "
                       f"{reader.describe_topics()}. Topic names are fix_node parameters "
                       "(scan_topic, ins_topic, dvl_topic, imu_topic): set them with --params")
    return notes
