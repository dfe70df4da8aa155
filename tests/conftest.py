"""Shared fixtures. Real pybullet (DIRECT); no mocks."""

from __future__ import annotations

import numpy as np
import pytest

from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.world_control.tasks import paper_task


@pytest.fixture
def core():
    env = RescueEnvCore(EnvConfig(), paper_task(1))
    yield env
    env.close()


@pytest.fixture
def env(core):
    """The lockstep environment in process: the same rules the environment service applies."""
    return LockstepEnv(core, "tb0")


@pytest.fixture
def services_net():
    """(port, client session, Tokens) on a router of this test's own, for tests that run service processes."""
    from tests.system import Tokens, client, free_port, router

    port = free_port()
    with router(port), client(port) as session:
        tokens = Tokens(session)
        yield port, session, tokens
        tokens.close()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
