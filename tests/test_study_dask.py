"""Studies on a real dask.distributed LocalCluster (loopback, two worker processes)."""

from __future__ import annotations

import logging
import os
import signal
from pathlib import Path

import pandas as pd
import pytest

from ehakit.study import execute_study, load_study, read_results

distributed = pytest.importorskip("distributed")

SPEC = """\
[montecarlo]
name = "dask"
controllers = ["esmobc", "pid"]
scenarios = ["fast-light"]
runs = 24
seed = 11
sampling = "random"
chunk_size = 2

[parameters]
"plant.beta" = { dist = "uniform", percent = 20 }
"plant.Ct" = { dist = "uniform", percent = 20 }
"scenario.load_mass" = { dist = "uniform", low = 1.0, high = 21.0 }
"scenario.reference.offset_deg" = { dist = "uniform", low = 100.0, high = 215.0 }
"sensor.noise_std" = 2e-5
"scenario.duration" = 1.5
"scenario.eval_window" = 0.5
"""


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.CRITICAL,
    )
    with cluster, distributed.Client(cluster) as c:
        c.wait_for_workers(2, timeout=120)
        yield c


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    (tmp / "spec.toml").write_text(SPEC)
    study = load_study(tmp / "spec.toml")
    execute_study(study, tmp / "out", workers=1)
    return study, read_results(tmp / "out")


def test_two_dask_workers_give_the_local_table_row_for_row(tmp_path: Path, client, serial):
    study, table = serial
    # By address, as `--scheduler` passes it.
    report = execute_study(study, tmp_path / "d", scheduler=client.scheduler.address)
    assert report.backend == "dask" and sorted(report.computed) == list(range(study.n_chunks))
    pd.testing.assert_frame_equal(read_results(tmp_path / "d"), table)


def test_killing_one_of_two_workers_mid_study_still_gives_the_serial_table(
    tmp_path: Path, client, serial
):
    study, table = serial
    pids = client.run(os.getpid)  # worker address -> process id
    killed: list[tuple[int, list]] = []

    def kill_after_first_chunk(chunk: int) -> None:
        if killed:
            return
        # Kill a worker that holds chunks right now, so the kill costs work to redo. At the
        # moment a chunk lands every worker may be between tasks; then wait for the next.
        busy = {a: keys for a, keys in client.processing().items() if keys}
        if not busy:
            return
        address = sorted(busy)[0]
        os.kill(pids[address], signal.SIGKILL)
        killed.append((pids[address], list(busy[address])))

    execute_study(study, tmp_path / "k", client=client, on_chunk=kill_after_first_chunk)
    assert killed and killed[0][1], "no busy worker was killed"
    victim = killed[0][0]
    pd.testing.assert_frame_equal(read_results(tmp_path / "k"), table)
    # The nanny brings a replacement worker up; the cluster is whole again.
    client.wait_for_workers(2, timeout=120)
    assert victim not in client.run(os.getpid).values()
