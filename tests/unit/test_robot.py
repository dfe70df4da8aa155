"""The URDF as pybullet loads it, and differential-drive kinematics."""

from __future__ import annotations

import math

import pybullet as pb
import pytest

from services.environment import robot


@pytest.fixture(scope="module")
def loaded():
    cid = pb.connect(pb.DIRECT)
    body = pb.loadURDF(
        str(robot.URDF_PATH), flags=pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_IMPLICIT_CYLINDER, physicsClientId=cid
    )
    yield cid, body
    pb.disconnect(physicsClientId=cid)


def _links(cid, body):
    return {
        pb.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j
        for j in range(pb.getNumJoints(body, physicsClientId=cid))
    }


def test_dimensions_and_masses(loaded):
    cid, body = loaded
    links = _links(cid, body)
    assert pb.getDynamicsInfo(body, -1, physicsClientId=cid)[0] == pytest.approx(2.4)
    base_shape = pb.getCollisionShapeData(body, -1, physicsClientId=cid)[0]
    assert base_shape[2] == pb.GEOM_CYLINDER and base_shape[3][1] == pytest.approx(0.177)
    wheel_y = []
    for name in ("wheel_left_link", "wheel_right_link"):
        shape = pb.getCollisionShapeData(body, links[name], physicsClientId=cid)[0]
        assert shape[2] == pb.GEOM_SPHERE and shape[3][0] == pytest.approx(robot.WHEEL_RADIUS)
        wheel_y.append(pb.getJointInfo(body, links[name], physicsClientId=cid)[14][1])
    assert abs(wheel_y[0] - wheel_y[1]) == pytest.approx(robot.WHEEL_SEPARATION)


def test_casters_are_frictionless(loaded):
    cid, body = loaded
    links = _links(cid, body)
    for name in robot.CASTER_LINKS:
        assert pb.getDynamicsInfo(body, links[name], physicsClientId=cid)[1] == 0.0  # lateral friction


def test_kinematics():
    left, right = robot.wheel_speeds(1.0, 0.0)
    assert left == right == pytest.approx(1.0 / 0.035)
    left, right = robot.wheel_speeds(0.0, 1.0)  # spin CCW: right wheel forward
    assert right == -left == pytest.approx(0.115 / 0.035)
    assert robot.body_twist(*robot.wheel_speeds(0.7, -1.2)) == pytest.approx((0.7, -1.2))


def test_clip_and_nan():
    assert robot.clip_command(3.0, -9.0) == (1.5, -1.5)
    assert robot.clip_command(0.2, 0.1) == (0.2, 0.1)
    with pytest.raises(ValueError, match="finite"):
        robot.clip_command(math.nan, 0.0)
    with pytest.raises(ValueError, match="finite"):
        robot.clip_command(0.0, math.inf)
