"""Shared fixtures, and each test's layer as its marker (README, "Tests"). Real pybullet (DIRECT), real
zenoh on 127.0.0.1; no mocks.

- `unit` (tests/unit/): no processes, no network; the whole layer runs in under a minute;
- `learning` (tests/learning/): learning runs in this process that must show learning (tens of seconds);
- `system` (tests/system/): real service processes, real zenoh sessions, the command line.

`pytest -m unit` runs one layer; `make test` runs all three.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.world_control.tasks import paper_task

LAYERS = ("unit", "learning", "system")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        layer = Path(str(item.fspath)).parent.name
        if layer not in LAYERS:
            raise pytest.UsageError(f"{item.nodeid}: every test lives in one of tests/{{{','.join(LAYERS)}}}/")
        item.add_marker(getattr(pytest.mark, layer))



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
    from tests.helpers import Tokens, client, free_port, router

    port = free_port()
    with router(port), client(port) as session:
        tokens = Tokens(session)
        yield port, session, tokens
        tokens.close()


@pytest.fixture(scope="module")
def secrets(tmp_path_factory):
    """A secrets directory of `sarl certs` for every identity of the topology (the router's certificate
    also names 10.213.0.1), made once per test module."""
    from deploy.certs import make_material
    from deploy.secure import identities
    from schemas.topology import load_topology

    out = tmp_path_factory.mktemp("secure") / "secrets"
    make_material(out, identities(load_topology()), hosts=("10.213.0.1",))
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
