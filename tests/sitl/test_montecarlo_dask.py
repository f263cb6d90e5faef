"""The Monte Carlo on Dask (sitl.montecarlo_dask, ``montecarlo --dask``): a LocalCluster of 2 worker
processes flies the same runs, bit for bit, as the process pool with the same chunking (each run
depends on (seed, run index) only); the scheduler address form; the message without the extra.

The expectations are the process pool's own results (another executor of the same campaign) and
hand-written messages; nothing is copied from the code under test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavguide.config import GuidanceConfig
from mavguide.guidance.polytope import Polytope
from sitl.montecarlo import CampaignSettings, MonteCarloError, Scenario, run_campaign

distributed = pytest.importorskip("distributed",
                                  reason="the `dask` extra (dask, distributed) is not installed")

WAYPOINTS = np.array([[0.0, 0.0, -2.0], [4.0, 0.0, -2.0], [4.0, 2.0, -2.0]])
BOX = Polytope.box([2.0, 1.0, -4.0], [3.0, 2.0, 0.0], name="beside")   # 1 m beside the first leg


def _scenario() -> Scenario:
    return Scenario(waypoints_ned=WAYPOINTS, obstacles=(BOX,), obstacle_names=("beside",))


def _settings(runs: int = 4) -> CampaignSettings:
    return CampaignSettings(runs=runs, seed=11, guidance=GuidanceConfig(perception_m=1.5), max_time_s=4.0,
                            settle_s=0.5)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    """A LocalCluster of 2 worker processes (one thread each), shared by this module's tests."""
    import logging

    c = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                 dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                                 silence_logs=logging.ERROR)
    try:
        yield c
    finally:
        c.close()


def _assert_same_runs(a: Any, b: Any) -> None:
    assert [r.index for r in a.runs] == [r.index for r in b.runs]
    for x, y in zip(a.runs, b.runs, strict=True):
        for key in ("t_s", "p_ned", "v_ned", "u_ned"):
            np.testing.assert_array_equal(getattr(x, key), getattr(y, key))
        assert x.brief() == y.brief()


def test_a_local_cluster_of_two_workers_flies_the_same_runs_as_the_process_pool(cluster: Any) -> None:
    pool = run_campaign(_scenario(), _settings(), workers=2, chunk_size=2)
    with distributed.Client(cluster) as client:
        on_dask = run_campaign(_scenario(), _settings(), executor=client.get_executor(), workers=2,
                               chunk_size=2)
    assert pool.executor == "ProcessPoolExecutor" and on_dask.chunks == 2
    assert all(r.worker_pid not in (0, os.getpid()) for r in on_dask.runs)   # flown on the workers
    _assert_same_runs(pool, on_dask)
    # the CPU of the workers is counted: each run's share of its chunk's thread time
    assert all(r.cpu_s > 0 for r in on_dask.runs)
    s = on_dask.summary()
    assert s["cpu_s"] >= sum(r.cpu_s for r in on_dask.runs) and s["cpu_s_per_run"] == s["cpu_s"] / 4


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl.montecarlo_cli", "montecarlo", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def _same_files(a: Path, b: Path) -> None:
    with np.load(a / "runs.npz") as za, np.load(b / "runs.npz") as zb:
        assert sorted(za.files) == sorted(zb.files)
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k])
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert sa["per_run"] == sb["per_run"]


def test_cli_dask_local_writes_the_same_runs_as_the_process_pool(tmp_path: Path) -> None:
    common = ["--runs", "4", "--chunk-size", "2", "--max-time", "3"]
    r = _cli(*common, "--dask", "local:2", "--out", str(tmp_path / "dask"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "4/4 runs" in r.stderr                                  # the progress line
    p = _cli(*common, "--workers", "2", "--quiet", "--out", str(tmp_path / "pool"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    _same_files(tmp_path / "dask", tmp_path / "pool")
    s = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert s["config"]["executor"] == "Dask LocalCluster of 2 workers" and s["config"]["chunks"] == 2
    assert s["cpu_s_per_run"] > 0
    assert sorted(x.name for x in (tmp_path / "dask").iterdir()) == ["runs.npz", "summary.json"]


def test_cli_dask_scheduler_address_flies_on_that_cluster(cluster: Any, tmp_path: Path) -> None:
    address = cluster.scheduler_address
    assert address.startswith("tcp://")
    common = ["--runs", "2", "--chunk-size", "1", "--max-time", "2", "--quiet"]
    r = _cli(*common, "--dask", address, "--out", str(tmp_path / "dask"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    p = _cli(*common, "--workers", "2", "--out", str(tmp_path / "pool"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    _same_files(tmp_path / "dask", tmp_path / "pool")
    s = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert s["config"]["executor"] == f"Dask scheduler {address}"


def test_bad_dask_options_are_one_line_errors(tmp_path: Path) -> None:
    for spec in ("local:0", "local:two", "udp://host:1", "tcp://host"):
        r = _cli("--dask", spec, "--out", str(tmp_path / "o"), cwd=tmp_path)
        assert r.returncode == 2 and "--dask" in r.stderr and "Traceback" not in r.stderr, spec
    assert not (tmp_path / "o").exists()


def test_without_the_extra_the_message_says_what_to_install(tmp_path: Path, monkeypatch: Any) -> None:
    from sitl.montecarlo_dask import require_dask

    monkeypatch.setitem(sys.modules, "distributed", None)      # import distributed -> ImportError
    with pytest.raises(MonteCarloError, match=r"pip install 'mavguide\[dask\]'"):
        require_dask()
    argv = ["montecarlo", "--runs", "1", "--dask", "local:2", "--out", str(tmp_path / "o")]
    code = ("import sys; sys.modules['distributed'] = None; from sitl.montecarlo_cli import cli; "
            f"sys.exit(cli({argv!r}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "pip install 'mavguide[dask]'" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_ctrl_c_stops_the_local_cluster_and_writes_nothing(tmp_path: Path) -> None:
    from mc_interrupt import interrupt_after_first_line

    out = tmp_path / "o"
    first, code, err = interrupt_after_first_line(["montecarlo", "--runs", "8", "--dask", "local:2",
                                                   "--out", str(out)])
    assert "0/8 runs" in first, first          # the cluster is up and the campaign is flying
    # the workers got the SIGINT too (the whole process group) and ignore it: no traceback from them
    assert code == 130 and "interrupted" in err and "Traceback" not in err, err
    assert list(out.iterdir()) == []
