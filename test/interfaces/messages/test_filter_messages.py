"""bathy_fix.interfaces.messages (messages -> the EKF runner's inputs) on duck-typed
(rosbags-like) messages: no ROS needed."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from bathy_fix.core.ekf_runner import DepthSample, FixSample, InsSample, SetPose
from bathy_fix.interfaces.messages import (MessageError, depth_from_pose, fix_from_pose,
                                   ins_from_odom, set_pose_from_pose)


def header(sec=100, nanosec=500_000_000, frame="map"):
    return NS(stamp=NS(sec=sec, nanosec=nanosec), frame_id=frame)


def pose(p=(1.0, 2.0, -3.0), q=(0.0, 0.0, 0.0, 1.0)):
    return NS(position=NS(x=p[0], y=p[1], z=p[2]), orientation=NS(x=q[0], y=q[1], z=q[2],
                                                                   w=q[3]))


def pwcs(cov, **kw):
    return NS(header=header(**kw), pose=NS(pose=pose(), covariance=np.asarray(cov).ravel()))


def odom(**kw):
    pc = np.diag([4.0, 4.0, 0.25, 1e-6, 1e-6, 1e-4])
    tc = np.diag([1e-4] * 3 + [1e-6] * 3)
    return NS(header=header(**kw), child_frame_id="base_link",
              pose=NS(pose=pose(), covariance=pc.ravel()),
              twist=NS(twist=NS(linear=NS(x=1.5, y=0.0, z=0.0), angular=NS(x=0, y=0, z=0.1)),
                       covariance=tc.ravel()))


def test_ins_from_odom():
    s = ins_from_odom(odom())
    assert isinstance(s, InsSample) and s.t == pytest.approx(100.5)
    np.testing.assert_allclose(s.velocity_body, [1.5, 0, 0])
    np.testing.assert_allclose(s.position_covariance, np.diag([4.0, 4.0, 0.25]))
    np.testing.assert_allclose(s.attitude_covariance, np.diag([1e-6, 1e-6, 1e-4]))
    np.testing.assert_allclose(s.angular_velocity, [0, 0, 0.1])
    assert ins_from_odom(odom(frame="odom")) == "frame"
    assert ins_from_odom(odom(sec=0, nanosec=0)) == "stamp"


def test_fix_depth_set_pose():
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag([0.5, 0.4, 0.09])
    cov[5, 5] = 1e-4
    f = fix_from_pose(pwcs(cov))
    assert isinstance(f, FixSample)
    np.testing.assert_allclose(f.covariance, np.diag([0.5, 0.4, 0.09]))
    assert fix_from_pose(pwcs(cov, frame="odom")) == "frame"
    d = depth_from_pose(pwcs(cov))
    assert isinstance(d, DepthSample) and d.z == -3.0 and d.sigma == pytest.approx(0.3)
    assert depth_from_pose(pwcs(np.zeros(36)), default_sigma=0.2).sigma == 0.2
    r = set_pose_from_pose(pwcs(cov, sec=0, nanosec=0))
    assert isinstance(r, SetPose) and r.t is None and r.yaw_variance == 1e-4
    z = pwcs(cov)
    z.pose.pose.orientation = NS(x=0.0, y=0.0, z=0.0, w=0.0)
    assert set_pose_from_pose(z).attitude_q is None
    with pytest.raises(MessageError, match="36"):
        fix_from_pose(pwcs(np.zeros(35)))


def test_ins_pose_z_measured_or_not_reaches_the_runner_as_a_depth():
    """covariance[14] > 0: the INS z is fused as a depth; an all-zero pose covariance: not."""
    from bathy_fix.core.ekf_runner import EkfRunner

    measured = EkfRunner()
    for k in range(3):
        measured.add_ins(ins_from_odom(odom(sec=100 + k)))
    assert measured.counts["depth_from_ins"] == 3 and measured.counts["depth_accepted"] == 3
    o = odom()
    o.pose.covariance = np.zeros(36)
    s = ins_from_odom(o)
    np.testing.assert_array_equal(s.position_covariance, np.zeros((3, 3)))
    unmeasured = EkfRunner()
    unmeasured.add_ins(s)
    assert "depth_from_ins" not in unmeasured.counts
    assert unmeasured.counts["init_z_unmeasured"] == 1
