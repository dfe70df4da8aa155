"""`sarl experiment --ray`: the jobs on a real Ray cluster of two nodes on this machine
(`ray.cluster_utils.Cluster`, one CPU each), bit-equal to the local pool, through a node killed mid-job,
with a job's own failure reported and the bad requests refused in one line (sarl/cluster.py)."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import require_extra

ray = require_extra("ray", "cluster")
from ray.cluster_utils import Cluster  # noqa: E402

from sarl import cluster as sarl_cluster  # noqa: E402
from services.session import free_port  # noqa: E402

pytestmark = [pytest.mark.timeout(300), pytest.mark.xdist_group("ray")]  # one Ray instance at a time
ROOT = Path(__file__).resolve().parents[2]
EXPERIMENT = ("experiment", "transfer-headroom", "--quick")  # two jobs of a few seconds each
TIMING = ("seconds", "seconds_this_run", "real_time", "plots", "profile")


def _sarl(*args: str, timeout: float = 240, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sarl.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def _lines(stderr: str) -> list[str]:
    """What sarl wrote to stderr, without the banner pybullet prints when it is imported."""
    return [line for line in stderr.strip().splitlines() if not line.startswith("pybullet build time")]


def _figures(out: Path) -> dict:
    """results.json without what measures time or names the backend."""

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in TIMING}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return strip(json.loads((out / "results.json").read_text()))


def _node_env(tmp: Path) -> dict:
    tmp.mkdir(parents=True, exist_ok=True)
    return {"RAY_worker_niceness": "0", "TMPDIR": str(tmp)}  # TMPDIR: where this node's jobs log


@pytest.fixture(scope="module")
def two_nodes(tmp_path_factory):
    """(cluster, the worker node, its TMPDIR): a head and a worker of one CPU each. A test that removes the
    worker adds another back (`_replace_worker`): the tests may run in any order."""
    tmp = tmp_path_factory.mktemp("ray")
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False,
                                                      "env_vars": _node_env(tmp / "head")})  # fmt: skip
    try:  # a worker that fails to join takes the head down with it
        worker = c.add_node(num_cpus=1, env_vars=_node_env(tmp / "worker"))
        c.wait_for_nodes()
        yield [c, worker, tmp / "worker"]
    finally:
        c.shutdown()


def _replace_worker(nodes: list) -> None:
    c, _, worker_tmp = nodes
    fresh_tmp = worker_tmp.with_name(worker_tmp.name + "+")
    nodes[1:] = [c.add_node(num_cpus=1, env_vars=_node_env(fresh_tmp)), fresh_tmp]
    c.wait_for_nodes()


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pool") / "run"
    done = _sarl(*EXPERIMENT, "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def test_the_same_seeds_on_two_nodes_give_the_local_pools_results_bit_for_bit(two_nodes, pool_run, tmp_path):
    c, _, _ = two_nodes
    done = _sarl(*EXPERIMENT, "--out", str(tmp_path / "ray"), "--ray", c.address)
    assert done.returncode == 0, done.stderr[-2000:]
    assert _figures(tmp_path / "ray") == _figures(pool_run)
    assert (tmp_path / "ray" / "episodes.csv").read_bytes() == (pool_run / "episodes.csv").read_bytes()
    for i in range(2):  # each job's episodes came back through Ray, written as the pool writes them
        name = f"episodes/{i:04d}.csv"
        assert (tmp_path / "ray" / name).read_bytes() == (pool_run / name).read_bytes()
    assert json.loads((tmp_path / "ray" / "sessions.json").read_text())[0]["ray"] == c.address


def test_a_run_begun_on_the_local_pool_resumes_on_ray_to_the_same_results(two_nodes, pool_run, tmp_path):
    c, _, _ = two_nodes
    out = tmp_path / "resumed"
    shutil.copytree(pool_run, out)
    for name in ("jobs/0001.json", "episodes/0001.csv", "results.json"):  # as if cut after the first job
        (out / name).unlink()
    done = _sarl(*EXPERIMENT, "--out", str(out), "--resume", "--ray", c.address)
    assert done.returncode == 0, done.stderr[-2000:]
    assert _figures(out) == _figures(pool_run)
    assert (out / "episodes.csv").read_bytes() == (pool_run / "episodes.csv").read_bytes()
    sessions = json.loads((out / "sessions.json").read_text())
    assert [s["jobs_finished"] for s in sessions] == [2, 1] and "ray" not in sessions[0] and "ray" in sessions[1]


def test_every_node_is_checked_and_a_job_that_raises_fails_the_run_with_its_traceback(two_nodes):
    c, _, _ = two_nodes
    ray.init(address=c.address, log_to_driver=False)
    try:
        answers = sarl_cluster.check_nodes()  # both nodes probed, though they share this host's address
        assert len({a["node_id"] for a in answers}) == 2 and all(a["version"] == "0.1.0" for a in answers)
        finished = []
        with pytest.raises(sarl_cluster.JobFailed) as failure:
            for i, result in sarl_cluster.run_each([1.0, 0.0, 4.0], math.log):
                finished.append((i, result))
        assert "job 1 failed" in str(failure.value) and "math domain error" in str(failure.value)
        assert "Traceback" in str(failure.value)
        assert 1 not in [i for i, _ in finished]
        # a job that takes its worker down each time: retried, then reported, not hung and not silent
        with pytest.raises(sarl_cluster.JobFailed, match=f"job 0 was lost {sarl_cluster.NODE_RETRIES + 1} times"):
            list(sarl_cluster.run_each([3], os._exit))
    finally:
        ray.shutdown()


def test_a_node_of_another_sarl_version_is_refused_before_any_job_runs(two_nodes, tmp_path):
    c, _, _ = two_nodes
    other = tmp_path / "other-sarl"
    for package in ("sarl", "schemas", "services", "deploy"):
        shutil.copytree(ROOT / package, other / package, ignore=shutil.ignore_patterns("__pycache__", "assets"))
    init = other / "sarl" / "__init__.py"
    init.write_text(init.read_text().replace('__version__ = "0.1.0"', '__version__ = "0.0.9"'))
    odd = c.add_node(num_cpus=1, env_vars={**_node_env(tmp_path / "odd"), "PYTHONPATH": str(other)})
    try:
        c.wait_for_nodes()
        out = tmp_path / "refused"
        # Not from ROOT: Ray puts the driver's directory on its workers' path, ahead of PYTHONPATH.
        done = _sarl(*EXPERIMENT, "--out", str(out), "--ray", c.address, cwd=tmp_path)
        assert done.returncode == 2, done.stderr[-2000:]
        line = done.stderr.strip().splitlines()[-1]
        assert "runs sarl 0.0.9" in line and "the head runs 0.1.0" in line and "Traceback" not in done.stderr
        assert not out.exists()  # nothing ran, nothing was written
    finally:
        c.remove_node(odd)


def test_a_worker_node_killed_mid_job_has_its_job_run_again_elsewhere_and_counted_once(two_nodes, pool_run,
                                                                                       tmp_path):  # fmt: skip
    """Two jobs on two one-CPU nodes: once the worker's job has begun (its log directory exists under the
    node's TMPDIR), the node is killed; the run ends with the undisturbed run's figures and each job saved
    once. A fresh worker node takes the killed one's place for the tests after this one."""
    c, worker, worker_tmp = two_nodes
    out, removed = tmp_path / "killed", False
    proc = subprocess.Popen([sys.executable, "-m", "sarl.cli", *EXPERIMENT, "--out", str(out), "--ray", c.address],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not list(worker_tmp.glob("sarl-job-*")):
            assert time.monotonic() < deadline and proc.poll() is None, "the worker node never began a job"
            time.sleep(0.05)  # a directory appearing has no event to wait on
        c.remove_node(worker, allow_graceful=False)
        removed = True
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if removed:
            _replace_worker(two_nodes)
    assert proc.returncode == 0, err[-2000:]
    assert _figures(out) == _figures(pool_run)
    assert (out / "episodes.csv").read_bytes() == (pool_run / "episodes.csv").read_bytes()  # no row twice
    assert json.loads((out / "sessions.json").read_text())[0]["jobs_finished"] == 2
    assert sorted(p.name for p in (out / "jobs").iterdir()) == ["0000.json", "0001.json"]


# ------------------------------------------------------------------------------------ bad requests


def test_an_unreachable_address_is_one_line_naming_it_within_ten_seconds(tmp_path):
    port = free_port()
    t0 = time.monotonic()
    done = _sarl(*EXPERIMENT, "--out", str(tmp_path / "x"), "--ray", f"127.0.0.1:{port}", timeout=60)
    assert done.returncode == 2 and time.monotonic() - t0 < 10 + 15  # 15 s: starting Python and sarl here
    assert _lines(done.stderr) == [f"sarl: --ray 127.0.0.1:{port}: no Ray head answers there "
                                                "(Connection refused)"]  # fmt: skip
    assert not (tmp_path / "x").exists()
    done = _sarl(*EXPERIMENT, "--out", str(tmp_path / "y"), "--ray", "headnode", timeout=60)
    assert done.returncode == 2 and "give local, auto or HOST:PORT" in done.stderr and "Traceback" not in done.stderr


def test_without_ray_the_error_names_the_extra_to_install(tmp_path):
    hide_ray = ("import sys; sys.modules['ray'] = None; from sarl.cli import main; "
                f"sys.exit(main({[*EXPERIMENT, '--out', str(tmp_path / 'x'), '--ray']!r}))")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", hide_ray], cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env={**os.environ})  # fmt: skip
    assert done.returncode == 2, done.stderr[-2000:]
    assert _lines(done.stderr) == [f"sarl: {sarl_cluster.INSTALL_HINT}"]
