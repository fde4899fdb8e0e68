"""The mini-sweep through a real distributed.LocalCluster (2 worker processes): the same
results as the local run, timing aside, also when a worker is killed mid-sweep."""

import os
import signal
import threading
import time

import pytest

distributed = pytest.importorskip("distributed")

from test_reproduce import MINI, baseline, runs_of  # noqa: E402

from refdop.reproduce.cli import main  # noqa: E402
from refdop.reproduce.cluster import DaskExecutor  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


@pytest.mark.benchmark
def test_dask_sweep_gives_the_local_results(cluster, tmp_path):
    out = tmp_path / "dask"
    assert main([*MINI, "--scheduler", cluster.scheduler_address, "--out", str(out)]) == 0
    want = os.path.join(baseline(), "results.jsonl")
    assert runs_of(out / "results.jsonl") == runs_of(want)
    assert sorted(os.listdir(out / "figures")) == sorted(os.listdir(os.path.join(baseline(),
                                                                                 "figures")))
    for name in os.listdir(os.path.join(baseline(), "checkpoints")):
        if name.endswith(".npz"):  # the same trained networks, byte for byte
            assert (out / "checkpoints" / name).read_bytes() == \
                open(os.path.join(baseline(), "checkpoints", name), "rb").read()


def _busy_worker(client) -> tuple[str, str] | None:
    """A worker running one of the sweep's units, and the unit's key."""
    for worker, keys in client.processing().items():
        for key in keys:
            if str(key).startswith("refdop-"):
                return worker, str(key)
    return None


@pytest.mark.benchmark
def test_a_killed_worker_loses_only_its_unit_which_is_retried(cluster, tmp_path):
    out = tmp_path / "killed"
    codes = []
    sweep = threading.Thread(target=lambda: codes.append(main(
        [*MINI, "--scheduler", cluster.scheduler_address, "--out", str(out)])))
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        # Fresh worker processes: their first unit loads the compiled kernels and lasts
        # long enough (a second or so) to be killed while it runs.
        client.restart()
        sweep.start()
        killed = None
        deadline = time.time() + 120
        while killed is None and sweep.is_alive() and time.time() < deadline:
            busy = _busy_worker(client)
            if busy is not None:
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed = busy
            time.sleep(0.002)
        sweep.join(timeout=300)
        story = client.story(killed[1]) if killed else []
    assert killed is not None, "the sweep ended before a worker could be killed"
    assert codes == [0]
    assert runs_of(out / "results.jsonl") == runs_of(os.path.join(baseline(), "results.jsonl"))
    # the scheduler saw the unit's worker die and ran the unit again elsewhere
    starts = [s for s in story if len(s) > 2 and s[2] == "processing"]
    assert len(starts) >= 2, story


def _slow_square(x):
    time.sleep(0.2)
    return x * x


def test_units_cancelled_by_a_lost_scheduler_connection_are_submitted_again(cluster):
    """Dropping the client's connection to the scheduler (through distributed's own comm
    object) cancels every future; each unfinished unit is submitted again, none lost."""
    ex = DaskExecutor(cluster.scheduler_address)
    submitted = []
    submit = ex._submit
    ex._submit = lambda fn, item, priority: submitted.append(item) or submit(fn, item, priority)
    got = []
    try:
        for o in ex.run(_slow_square, list(range(6))):
            got.append((o.item, o.value, o.error))
            if len(got) == 1:
                ex.client.loop.add_callback(ex.client.scheduler_comm.comm.abort)
    finally:
        ex.close()
    assert sorted(got) == [(x, x * x, None) for x in range(6)]
    assert len(submitted) > 6  # some were submitted twice
