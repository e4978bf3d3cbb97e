"""`dreamsac sweep`: signals to a local sweep reach its running job (issue 42), and grids with
mistyped values are refused with one line. The sweep's other tests are in test_evaluation.py
(the runner on a two-job grid) and test_offline.py (offline grids)."""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

# a job that runs long enough to be stopped mid-run (A), and one the stopped sweep must not start (B)
GRID = """
name: signals
tasks: [probe:pendulum]
seeds: [0]
phases: [train]
preset: [tiny]
set: [train.progress=false, threads=1, train.prefill=40, train.log_every=20, env.time_limit=30,
      train.train_ratio=1, train.steps=400]
methods:
  A: {method: dreamerv3}
  B: {method: dreamerv3, set: [train.steps=60]}
"""


def _wait_for(predicate, timeout=240.0, what="condition"):
    start = time.time()
    while not predicate():
        if time.time() - start > timeout:
            raise TimeoutError(f"{what} not reached in {timeout} s")
        time.sleep(0.1)


def _children(pid: int) -> list[int]:
    """The child processes of `pid` (Linux: /proc/PID/task/*/children)."""
    out = []
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        with contextlib.suppress(OSError):
            out += [int(p) for p in f.read_text().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _sweep(grid: Path, root: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "dreamsac.cli", "sweep", str(grid), "--local", "--root", str(root)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=grid.parent,
                            start_new_session=True)  # nothing sent to it reaches pytest's process group


@pytest.mark.slow
def test_sigterm_to_a_local_sweep_stops_its_job_records_interrupted_and_a_rerun_completes(tmp_path):
    if not Path("/proc/self/task").is_dir():
        pytest.skip("needs /proc to find the job's process")
    from dreamsac import sweep

    grid = tmp_path / "signals.yaml"
    grid.write_text(GRID)
    root = tmp_path / "root"
    jobs = {j.meta["label"]: j for j in sweep.expand(sweep.load_grid(grid), root)}
    run = jobs["A"].run
    parent = _sweep(grid, root)
    job_pid = None
    try:
        _wait_for(lambda: (run / "metrics.jsonl").exists() and (run / "metrics.jsonl").read_text().strip(),
                  what="the job's first metrics row")
        (job_pid,) = _children(parent.pid)            # the job, running
        assert os.getsid(job_pid) == job_pid            # in its own session: a terminal's Ctrl-C reaches the sweep only
        parent.send_signal(signal.SIGTERM)              # the parent only
        out, err = parent.communicate(timeout=180)
    finally:
        if parent.poll() is None:
            parent.kill()
        if job_pid and _alive(job_pid):
            os.killpg(job_pid, signal.SIGKILL)
    assert parent.returncode == 143, (out, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGTERM" in lines[0] and "rerun the same command" in lines[0], err
    assert f"dreamsac sweep {grid} --local --root {root}" in lines[0]
    # no orphan: the job's process is gone and its run directory's lock is free
    assert not _alive(job_pid)
    with open(run / ".lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fh, fcntl.LOCK_UN)
    record = json.loads(sweep._status_file(root, jobs["A"]).read_text())
    assert record["status"] == "interrupted" and record["rc"] == 143 and record["signal"] == signal.SIGTERM
    assert (run / "checkpoint.pt").exists()
    assert sweep.status(root, jobs["B"]) is None and not jobs["B"].run.exists()    # no further job ran
    assert "INTERRUPTED" in out and "1 not started" in out

    again = _sweep(grid, root)                           # the rerun resumes A and runs B
    out2, err2 = again.communicate(timeout=300)
    assert again.returncode == 0, (out2, err2)
    assert sweep.status(root, jobs["A"]) == "done" and sweep.status(root, jobs["B"]) == "done"
    assert "--resume" in json.loads(sweep._status_file(root, jobs["A"]).read_text())["argv"]


def test_stop_signals_forward_to_the_job_group_and_the_third_kills_it(tmp_path):
    """_StopSignals on a job that ignores SIGTERM: the first two SIGTERMs to the sweep are
    forwarded (and ignored), the third kills the job's process group; the job ran in its own
    session, and `signum` holds the first signal."""
    from dreamsac.sweep import _StopSignals

    ready, got = tmp_path / "ready", tmp_path / "sid"
    code = ("import os, signal, sys, time\n"
            "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            f"open({str(got)!r}, 'w').write(str(os.getsid(0) == os.getpid()))\n"
            f"open({str(ready)!r}, 'w').close()\n"
            "time.sleep(120)\n")

    def send_three():
        _wait_for(ready.exists, timeout=60, what="the job's start")
        for _ in range(3):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.3)

    old = signal.getsignal(signal.SIGTERM)
    sender = threading.Thread(target=send_three, daemon=True)
    start = time.time()
    with _StopSignals() as signals, signals.job() as job_setup:
        sender.start()
        rc = subprocess.call([sys.executable, "-c", code], start_new_session=True, preexec_fn=job_setup)
        sender.join(timeout=30)
    assert signal.getsignal(signal.SIGTERM) is old                       # the handler is put back
    assert rc == -signal.SIGKILL and time.time() - start < 60
    assert signals.signum == signal.SIGTERM and signals.count == 3
    assert got.read_text() == "True"


def test_a_signal_before_the_job_starts_keeps_it_from_starting(tmp_path):
    """A signal that came before the fork: the job's process exits 128 + it before it execs."""
    from dreamsac.sweep import _StopSignals

    with _StopSignals() as signals, signals.job() as job_setup:
        signals.signum = signal.SIGINT
        rc = subprocess.call([sys.executable, "-c", f"open({str(tmp_path / 'ran')!r}, 'w')"],
                             start_new_session=True, preexec_fn=job_setup)
    assert rc == 130 and not (tmp_path / "ran").exists()


@pytest.mark.parametrize("text, key", [
    ("seeds: [zero]", "'seeds'"),
    ("seeds: [-1]", "'seeds'"),
    ("seeds: [0]\ncpus_per_job: two", "'cpus_per_job'"),
    ("seeds: [0]\nvariants: gravity", "'variants'"),
    ("seeds: [0]\nset: train.steps=10", "'set'"),
    ("seeds: [0]\ncollect: {episodes: many}", "'collect.episodes'"),
])
def test_a_grid_with_a_mistyped_value_is_refused_with_one_line(tmp_path, text, key):
    from dreamsac.cli import main

    grid = tmp_path / "typo.yaml"
    grid.write_text(f"tasks: [probe:pendulum]\n{text}\nphases: [train]\nmethods: {{A: {{method: dreamerv3}}}}\n")
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["sweep", str(grid), "--local", "--root", str(tmp_path / "root")])
    assert rc == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and str(grid) in lines[0] and key in lines[0] and "Traceback" not in err.getvalue()
    assert not (tmp_path / "root").exists()                             # refused before anything ran
