"""The paper's state, bins and rewards (docs/environment.md, "Readings of the paper") as pure functions."""

from __future__ import annotations

import math

import pytest

from services.environment import geometry as g


def test_wraps():
    assert g.wrap180(190.0) == pytest.approx(-170.0)
    assert g.wrap180(-180.0) == pytest.approx(180.0)
    assert g.wrap180(180.0) == pytest.approx(180.0)
    assert g.wrap360(-10.0) == pytest.approx(350.0)


def test_relative_geometry_signs():
    left = g.relative_geometry(0, 0, 0, 0, 2)  # target straight to the left: +90, CCW positive
    assert left.d == pytest.approx(2.0) and left.omega_deg == pytest.approx(90.0)
    right = g.relative_geometry(0, 0, 0, 0, -2)
    assert right.omega_deg == pytest.approx(-90.0) and right.beta_deg == pytest.approx(270.0)
    behind = g.relative_geometry(1, 1, math.pi / 2, 1, 0)  # heading +y, target at -y
    assert abs(behind.omega_deg) == pytest.approx(180.0) and behind.zeta_deg == pytest.approx(90.0)


def test_bins_round_half_up_and_wrap():
    assert g.round_half_up(0.5) == 1 and g.round_half_up(2.5) == 3  # not banker's rounding
    assert g.angle_bin(5.9) == 0 and g.angle_bin(6.0) == 1
    assert g.angle_bin(-5.0) == 0 and g.angle_bin(-7.0) == 29
    assert g.angle_bin(180.0) == g.angle_bin(-180.0) == 15  # the two ends of the circle are one bin
    assert g.angle_bin(359.0) == 0
    assert g.distance_bin(0.49, 8) == 0 and g.distance_bin(0.5, 8) == 1 and g.distance_bin(40.0, 8) == 7


def test_q_success_readings():
    assert g.q_success(0.4, 17.0) and g.q_success(0.4, -17.0)
    assert not g.q_success(0.4, 19.0) and not g.q_success(0.6, 0.0)
    # literal reading on [0, 360): a target slightly to the right (-5 deg = 355 deg) fails
    assert g.q_success(0.4, 10.0, "literal") and not g.q_success(0.4, -5.0, "literal")


def test_pg_success_readings():
    assert g.pg_success(0.5, 11.0) and g.pg_success(0.5, -11.0)
    assert not g.pg_success(0.5, 12.0) and not g.pg_success(0.56, 0.0)
    assert g.pg_success(0.5, 0.1, "literal") and not g.pg_success(0.5, 1.0, "literal")
    assert not g.pg_success(0.5, -0.1, "literal")  # 359.9 deg


def test_rewards():
    assert g.q_reward(True) == 100.0 and g.q_reward(False) == -1.0
    assert g.pg_reward(True, 1.0) == 100.0
    assert g.pg_reward(False, -1.2) == pytest.approx(-0.6)
