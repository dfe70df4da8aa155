"""Shared fixtures, and each test's layer as its marker (README, "Tests"). Real pybullet (DIRECT), real
zenoh on 127.0.0.1; no mocks.

- `unit` (tests/unit/): no processes, no network; the whole layer runs in under a minute;
- `learning` (tests/learning/): learning runs in this process that must show learning (tens of seconds);
- `system` (tests/system/): real service processes, real zenoh sessions, the command line.

`pytest -m unit` runs one layer; `make test` runs all three, over pytest-xdist workers: the tests start
longest first (as `tests/durations.json` recorded them; `make durations` records them again), so that no
long test starts last on a worker while the other waits. Tests that share a machine-wide resource (a Ray
instance) carry `@pytest.mark.xdist_group(...)` and run on one worker, one after another.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from services.environment.config import EnvConfig
from services.environment.core import RescueEnvCore
from services.environment.lockstep import LockstepEnv
from services.world_control.tasks import paper_task

LAYERS = ("unit", "learning", "system")
DURATIONS = Path(__file__).with_name("durations.json")


def recorded_durations() -> dict[str, float]:
    """{test node id: seconds} of the last `make durations`; {} without the file (a test new since then
    counts as 0 s and starts after the recorded ones)."""
    try:
        return {str(k): float(v) for k, v in json.loads(DURATIONS.read_text()).items()}
    except FileNotFoundError:
        return {}


def pytest_configure(config) -> None:
    """Each test session (each xdist worker) gets a run directory of its own for the peer links' sockets
    (`services.session.peer_socket`), inherited by every service it starts, so that no test shares one with
    a sarl running on the machine or with another session. Removed at the end."""
    config._sarl_run_dir = tempfile.mkdtemp(prefix="sarl-test-")  # mode 0700, as peer_socket requires
    os.environ["SARL_RUN_DIR"] = config._sarl_run_dir


def pytest_unconfigure(config) -> None:
    if run_dir := getattr(config, "_sarl_run_dir", None):
        shutil.rmtree(run_dir, ignore_errors=True)


def pytest_addoption(parser) -> None:
    parser.addoption("--record-durations", action="store_true",
                     help=f"write each test's seconds (setup + call + teardown) to {DURATIONS.name}")  # fmt: skip
    parser.addoption("--record-cpu", metavar="FILE",
                     help="write each test's CPU seconds (its worker's and its waited-for children's, which "
                          "include the services a supervisor it ran waited for) to FILE, as JSON")  # fmt: skip


_measured: dict[str, float] = {}
_cpu: dict[str, float] = {}


def _cpu_now() -> float:
    import resource

    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """With --record-cpu: the CPU a test's phase took rides on its report, which xdist sends to the
    controller."""
    started = getattr(item, "_cpu_started", None)
    outcome = yield
    if item.config.getoption("--record-cpu"):
        now = _cpu_now()
        outcome.get_result().user_properties.append(("cpu_s", now - (started if started is not None else now)))
        item._cpu_started = now


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if item.config.getoption("--record-cpu"):
        item._cpu_started = _cpu_now()
    yield


def pytest_runtest_logreport(report) -> None:
    """Sums each test's phases; under xdist the controller sees every worker's reports."""
    _measured[report.nodeid] = _measured.get(report.nodeid, 0.0) + report.duration
    for name, value in report.user_properties:
        if name == "cpu_s":
            _cpu[report.nodeid] = _cpu.get(report.nodeid, 0.0) + value


def pytest_sessionfinish(session, exitstatus) -> None:
    if hasattr(session.config, "workerinput"):
        return  # the controller writes, from every worker's reports
    if session.config.getoption("--record-durations"):
        DURATIONS.write_text(json.dumps({k: round(v, 2) for k, v in sorted(_measured.items())}, indent=0) + "\n")
    if path := session.config.getoption("--record-cpu"):
        Path(path).write_text(json.dumps({k: round(v, 2) for k, v in sorted(_cpu.items())}, indent=0) + "\n")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        layer = Path(str(item.fspath)).parent.name
        if layer not in LAYERS:
            raise pytest.UsageError(f"{item.nodeid}: every test lives in one of tests/{{{','.join(LAYERS)}}}/")
        item.add_marker(getattr(pytest.mark, layer))
    seconds = recorded_durations()
    items.sort(key=lambda item: -seconds.get(item.nodeid, 0.0))  # stable: equal times keep file order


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
    """A secrets directory of `sarl certs --robots tb0,tb1` (the router's certificate also names
    10.213.0.1), made once per test module."""
    from deploy.certs import make_material
    from deploy.secure import identities
    from schemas.topology import load_topology

    out = tmp_path_factory.mktemp("secure") / "secrets"
    make_material(out, identities(load_topology(), ("tb0", "tb1")), hosts=("10.213.0.1",))
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
