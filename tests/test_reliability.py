"""Runs that survive a bad day (docs/reliability.md): kills, signals, NaN batches, a second
process, corrupt or full files, hostile names. Each test reproduces one failure of issue 14."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.cli import main
from dreamsac.config import load_config
from dreamsac.replay import Replay, ReplayError
from dreamsac.rundir import RunError, RunInUse, RunLock, holds_run
from dreamsac.rundir import NonFiniteError
from dreamsac.train import Trainer

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]
FAST = ["env.name=probe:pendulum", "train.progress=false", "train.prefill=40", "train.log_every=20",
        "env.time_limit=30", "threads=1"]


def cfg(*extra):
    return load_config(["tiny"], [*FAST, *extra])


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def rows(logdir: Path) -> list[dict]:
    return [json.loads(line) for line in (logdir / "metrics.jsonl").read_text().splitlines()]


def spawn(logdir: Path, *sets: str, resume: bool = False) -> subprocess.Popen:
    argv = [sys.executable, "-m", "dreamsac.cli", "train", "--logdir", str(logdir)]
    argv += ["--resume"] if resume else ["--preset", "tiny"]
    argv += ["--set", *([] if resume else FAST), *sets]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def wait_for(predicate, timeout=240.0):
    start = time.time()
    while not predicate():
        if time.time() - start > timeout:
            raise TimeoutError("condition not reached")
        time.sleep(0.2)


def saved_step(logdir: Path) -> int:
    try:
        return ckpt.load_checkpoint(logdir / "checkpoint.pt")["counters"]["step"]
    except (FileNotFoundError, ckpt.CorruptCheckpoint):
        return -1


# ----------------------------------------------------------------------------- kill -9, SIGTERM
def test_kill9_then_resume_keeps_counters_replay_and_metrics_consistent(tmp_path):
    logdir = tmp_path / "run"
    proc = spawn(logdir, "train.steps=100000", "train.save_every=25")
    wait_for(lambda: saved_step(logdir) >= 50)
    wait_for(lambda: max((r["step"] for r in rows(logdir)), default=0) > saved_step(logdir) + 5)
    proc.kill()                                                     # SIGKILL: no handler runs
    proc.wait()
    at_kill = saved_step(logdir)
    assert main(["train", "--logdir", str(logdir), "--resume", "--set", f"train.steps={at_kill + 30}"]) == 0
    state = ckpt.load_checkpoint(logdir / "checkpoint.pt")
    assert state["counters"]["step"] == at_kill + 30
    steps = [r["step"] for r in rows(logdir)]
    assert steps == sorted(set(steps)), "metrics rows repeat or go back in time"
    listing = dict(state["replay"]["episodes"])
    on_disk = {}
    for f in (logdir / "replay").glob("*.npz"):
        on_disk[f.name.split(".")[0]] = len(np.load(f)["is_first"])
    assert on_disk == listing, "replay files on disk differ from what the checkpoint counts"
    finished = sum(bool(np.load(f)["is_last"][-1]) for f in (logdir / "replay").glob("*.npz"))
    assert finished == state["counters"]["episodes"]


def test_sigterm_checkpoints_and_exits_143_then_resumes(tmp_path):
    logdir = tmp_path / "run"
    proc = spawn(logdir, "train.steps=100000", "train.save_every=1000")
    wait_for(lambda: (logdir / "metrics.jsonl").exists() and len(rows(logdir)) >= 3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    step = saved_step(logdir)
    assert f"interrupted at step {step}" in err and "--resume" in err
    assert "done:" not in err
    assert main(["train", "--logdir", str(logdir), "--resume", "--set", f"train.steps={step + 5}"]) == 0
    assert saved_step(logdir) == step + 5


def test_sigint_with_two_env_workers_is_quiet_and_exits_130(tmp_path):
    logdir = tmp_path / "run"
    proc = spawn(logdir, "train.steps=100000", "env.num_envs=2")
    wait_for(lambda: (logdir / "metrics.jsonl").exists() and len(rows(logdir)) >= 2)
    os.killpg(os.getpgid(proc.pid), 0)                              # the group exists
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "BrokenPipe" not in err and "Traceback" not in err
    assert saved_step(logdir) > 0


def test_sweep_marks_an_interrupted_job_and_resumes_it(tmp_path, monkeypatch):
    from dreamsac import sweep

    run = tmp_path / "root" / "job"
    job = sweep.Job(id="job", argv=["train", "--logdir", str(run)], run=run)
    monkeypatch.setattr(sweep.subprocess, "call", lambda *a, **k: 143)
    assert sweep.run_job(job, str(tmp_path / "root"), 1)["status"] == "interrupted"
    assert sweep.status(tmp_path / "root", job) == "interrupted"      # not done: a rerun runs it
    run.mkdir(parents=True)
    (run / "checkpoint.pt").write_bytes(b"x")
    seen = {}
    monkeypatch.setattr(sweep.subprocess, "call", lambda argv, **k: seen.setdefault("argv", argv) and 0)
    assert sweep.run_job(job, str(tmp_path / "root"), 1)["status"] == "done"
    assert "--resume" in seen["argv"]


# ----------------------------------------------------------------------------- non-finite
def test_nan_batch_skips_the_step_and_a_streak_stops_without_touching_the_checkpoint(tmp_path, monkeypatch):
    trainer = Trainer(cfg("train.steps=60"), tmp_path)
    trainer.run()
    good = digest(tmp_path / "checkpoint.pt")
    trainer = Trainer(cfg("train.steps=200", "train.max_nonfinite=3", "train.save_every=0"), tmp_path, resume=True)
    before = {k: v.clone() for k, v in trainer.agent.state_dict().items()}
    sample = trainer.replay.sample

    def poisoned(*args, **kwargs):
        batch = sample(*args, **kwargs)
        batch["reward"][:] = np.nan
        return batch

    monkeypatch.setattr(trainer.replay, "sample", poisoned)
    with pytest.raises(NonFiniteError, match=r"3 updates in a row.*replay") as err:
        trainer.run()
    assert str(tmp_path / "replay") in str(err.value)               # names the files sampled
    assert digest(tmp_path / "checkpoint.pt") == good               # not overwritten after the error
    after = trainer.agent.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)    # every step was skipped
    assert trainer.agent.ac.retnorm.high.isfinite() and not ckpt.nonfinite_tensors(after)


def test_nonfinite_gradient_skips_only_that_optimiser_step():
    from dreamsac.optim import clipped_step as _step

    w = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.AdamW([w], 0.1)
    norm = _step(opt, (w * torch.tensor([1.0, float("inf"), 1.0])).sum(), [w], 100.0)
    assert not torch.isfinite(norm) and torch.equal(w.detach(), torch.ones(3)) and not opt.state
    norm = _step(opt, w.sum(), [w], 100.0)
    assert torch.isfinite(norm) and not torch.equal(w.detach(), torch.ones(3))


def test_a_checkpoint_is_never_written_from_nonfinite_weights(tmp_path):
    trainer = Trainer(cfg("train.steps=50"), tmp_path)
    trainer.run()
    good = digest(tmp_path / "checkpoint.pt")
    trainer = Trainer(cfg("train.steps=50"), tmp_path, resume=True)
    with torch.no_grad():
        next(trainer.agent.wm.parameters()).fill_(float("nan"))
    assert trainer.save() is False
    assert digest(tmp_path / "checkpoint.pt") == good
    trainer.close()


def test_a_crash_in_the_update_saves_nothing(tmp_path, monkeypatch):
    trainer = Trainer(cfg("train.steps=50"), tmp_path)
    trainer.run()
    good = digest(tmp_path / "checkpoint.pt")
    trainer = Trainer(cfg("train.steps=100"), tmp_path, resume=True)
    monkeypatch.setattr(trainer.agent, "train_step", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        trainer.run()
    assert digest(tmp_path / "checkpoint.pt") == good


# ----------------------------------------------------------------------------- rotation
def test_resume_falls_back_to_the_previous_checkpoint(tmp_path, capsys):
    trainer = Trainer(cfg("train.steps=50"), tmp_path)
    trainer.run()
    Trainer(cfg("train.steps=70"), tmp_path, resume=True).run()
    assert ckpt.load_checkpoint(tmp_path / "checkpoint.prev.pt")["counters"]["step"] == 50
    (tmp_path / "checkpoint.pt").write_bytes(b"truncated")           # a damaged newest file
    again = Trainer(cfg("train.steps=70"), tmp_path, resume=True)
    assert again.step == 50 and again.resumed_from.name == "checkpoint.prev.pt"
    assert "previous checkpoint" in capsys.readouterr().out
    assert len(again.replay) == sum(n for _, n in ckpt.load_checkpoint(tmp_path / "checkpoint.prev.pt")
                                    ["replay"]["episodes"])
    again.close()


# ----------------------------------------------------------------------------- one writer
def test_a_second_process_is_refused_and_a_stale_lock_does_not_block(tmp_path):
    first = Trainer(cfg("train.steps=50"), tmp_path)
    with pytest.raises(RunInUse, match=f"PID {os.getpid()}"):
        Trainer(cfg("train.steps=50"), tmp_path, resume=True)
    first.run()                                                     # releases the lock at the end
    Trainer(cfg("train.steps=60"), tmp_path, resume=True).run()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from dreamsac.rundir import RunLock; "
                               f"lock = RunLock({str(tmp_path)!r}); print('locked', flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    with pytest.raises(RunInUse):
        RunLock(tmp_path)
    holder.kill()
    holder.wait()
    RunLock(tmp_path).release()                                     # the kernel dropped the lock


def test_a_fresh_run_refuses_an_old_run_directory_unless_overwrite(tmp_path):
    Trainer(cfg("train.steps=45"), tmp_path).run()
    with pytest.raises(RunError, match="already holds a run.*--resume.*--overwrite"):
        Trainer(cfg("train.steps=45", "env.name=probe:spring"), tmp_path)
    (tmp_path / "eval_dreamsac.dt_0.5").mkdir()                     # an `evaluate --set` of the old run
    (tmp_path / "eval_dreamsac.dt_0.5" / "metrics.json").write_text("{}")
    (tmp_path / "notes.txt").write_text("mine")
    assert "eval_dreamsac.dt_0.5/" in holds_run(tmp_path)
    trainer = Trainer(cfg("train.steps=45", "env.name=probe:spring"), tmp_path, overwrite=True)
    assert not (tmp_path / "eval_dreamsac.dt_0.5").exists()          # it scored the checkpoint now gone
    assert (tmp_path / "notes.txt").read_text() == "mine"            # what is not the run's stays
    trainer.run()
    assert ckpt.load_checkpoint(tmp_path / "checkpoint.pt")["config"]["env"]["name"] == "probe:spring"
    assert len(rows(tmp_path)) == len([r for r in rows(tmp_path) if r["step"] <= 45])
    assert trainer.replay.total_added == 46                         # nothing adopted from the old run


def test_resume_removes_tmp_leftovers_and_metrics_after_the_checkpoint(tmp_path):
    Trainer(cfg("train.steps=50"), tmp_path).run()
    (tmp_path / ".checkpoint.pt.abc.tmp").write_bytes(b"x" * 100)
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"step": 999, "wm/loss": 1.0}) + "\n{cut by a crash\n")
    trainer = Trainer(cfg("train.steps=50"), tmp_path, resume=True)
    assert not list(tmp_path.glob(".*.tmp"))
    assert max(r["step"] for r in rows(tmp_path)) == 50
    trainer.close()


# ----------------------------------------------------------------------------- files
def test_run_files_get_the_umask_mode_not_0600(tmp_path):
    old = os.umask(0o022)
    try:
        ckpt.atomic_write_text(tmp_path / "a.txt", "x")
        ckpt.save_rotating(tmp_path / "c.pt", {"x": torch.zeros(1)})
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "c.pt").stat().st_mode & 0o777 == 0o644


def test_a_full_disk_is_reported_and_the_previous_checkpoint_kept(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.call(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                                            stderr=subprocess.DEVNULL) != 0:
        pytest.skip("needs root and tmpfs to fill a disk")
    try:
        ckpt.save_rotating(mnt / "checkpoint.pt", {"w": torch.ones(1000)})
        good = digest(mnt / "checkpoint.pt")
        with pytest.raises(ckpt.DiskFull, match="no space left"):
            ckpt.save_rotating(mnt / "checkpoint.pt", {"w": torch.ones(1_000_000)})
        assert digest(mnt / "checkpoint.pt") == good and not list(mnt.glob(".*.tmp"))
    finally:
        subprocess.call(["umount", str(mnt)])


def test_replay_errors_name_the_file_and_check_images(tmp_path):
    (tmp_path / "notes.npz").write_text("just text")
    with pytest.raises(ReplayError, match=r"notes\.npz.*not an \.npz archive"):
        Replay(tmp_path, 100).load()
    (tmp_path / "notes.npz").unlink()
    steps = {"image": np.zeros((5, 8, 8, 3), np.float64), "action": np.zeros((5, 1), np.float32),
             "reward": np.zeros(5, np.float32), "is_first": np.zeros(5, bool), "is_terminal": np.zeros(5, bool)}
    np.savez(tmp_path / "float.npz", **steps)
    with pytest.raises(ReplayError, match=r"float\.npz.*uint8"):
        Replay(tmp_path, 100).load()


def test_cli_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, capsys):
    Trainer(cfg("train.steps=45"), tmp_path).run()
    (tmp_path / "config.yaml").write_text("model: [unclosed\n")
    assert main(["train", "--logdir", str(tmp_path), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "config.yaml" in err and "not valid YAML" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert main(["--debug", "train", "--logdir", str(tmp_path), "--resume"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_resume_may_repair_the_batch_but_not_the_model(tmp_path, capsys):
    Trainer(cfg("train.steps=45"), tmp_path).run()
    assert main(["train", "--logdir", str(tmp_path), "--resume", "--set", "model.deter=8"]) == 2
    assert "cannot change model.deter" in capsys.readouterr().err
    assert main(["train", "--logdir", str(tmp_path), "--resume", "--set", "replay.batch=0"]) == 2
    assert "'replay.batch' must be > 0" in capsys.readouterr().err
    assert main(["train", "--logdir", str(tmp_path), "--resume", "--set", "replay.batch=2",
                 "replay.length=8", "train.steps=50"]) == 0


# ----------------------------------------------------------------------------- reports
def test_report_stays_under_out_escapes_names_and_skips_bad_runs(tmp_path, capsys):
    from dreamsac.evaluation.report import build_report

    root = tmp_path / "runs"
    for i, name in enumerate(["dmc:../../../escaped", "<script>alert(1)</script>"]):
        run = root / f"r{i}"
        run.mkdir(parents=True)
        (run / "checkpoint.pt").write_bytes(b"x")
        (run / "config.yaml").write_text(json.dumps({"method": "dreamerv3", "seed": 0,
                                                     "env": {"name": name, "variant": "../up"}}))
        (run / "metrics.jsonl").write_text("".join(json.dumps({"step": s, "eval/return_mean": float(s)}) + "\n"
                                                   for s in (10, 20)))
    bad = root / "broken"
    bad.mkdir()
    (bad / "checkpoint.pt").write_bytes(b"x")
    (bad / "config.yaml").write_text("method: [unclosed")
    before = set(tmp_path.rglob("*"))
    out = tmp_path / "report"
    build_report([root], out)
    created = set(tmp_path.rglob("*")) - before
    assert created and all(out in p.parents or p == out for p in created), created
    md = (out / "report.md").read_text()
    assert "<script>" not in md and "&lt;script&gt;" in md
    err = capsys.readouterr().err
    assert "skipping" in err and "broken" in err


# ----------------------------------------------------------------------------- issue 42: nothing deleted first
def _run_digests(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): digest(p) for p in sorted(d.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def test_overwrite_keeps_the_old_run_when_the_new_one_cannot_start(tmp_path):
    Trainer(cfg("train.steps=45"), tmp_path).run()
    before = _run_digests(tmp_path)

    def boom(*_a, **_k):
        raise RuntimeError("the model does not fit in memory")

    with pytest.raises(RuntimeError, match="does not fit"):
        Trainer(cfg("train.steps=45"), tmp_path, overwrite=True, make_agent=boom)
    assert _run_digests(tmp_path) == before and not (tmp_path / ".overwritten").exists()

    def stopped(*_a, **_k):                                         # SIGTERM while the new run starts
        from dreamsac.errors import Interrupted
        raise Interrupted(signal.SIGTERM)

    with pytest.raises(BaseException, match="signal 15"):
        Trainer(cfg("train.steps=45"), tmp_path, overwrite=True, make_agent=stopped)
    assert _run_digests(tmp_path) == before
    trainer = Trainer(cfg("train.steps=45", "env.name=probe:spring"), tmp_path, overwrite=True)
    assert (tmp_path / ".overwritten").is_dir()                     # set aside, not yet deleted
    trainer.run()
    assert not (tmp_path / ".overwritten").exists()                 # deleted once the new run ran
    assert ckpt.load_checkpoint(tmp_path / "checkpoint.pt")["config"]["env"]["name"] == "probe:spring"


def test_a_kill_during_an_overwrite_start_brings_the_old_run_back(tmp_path, capsys):
    from dreamsac.rundir import open_run, set_aside

    Trainer(cfg("train.steps=45"), tmp_path).run()
    before = _run_digests(tmp_path)
    set_aside(tmp_path)                                             # what --overwrite does first ...
    (tmp_path / "config.yaml").write_text("the new run's\n")        # ... then kill -9 before a checkpoint
    with RunLock(tmp_path):
        open_run(tmp_path, resume=True, overwrite=False)
    assert "old run is back" in capsys.readouterr().out
    assert _run_digests(tmp_path) == before


def test_fit_overwrite_checks_the_data_before_touching_the_run(tmp_path):
    from dreamsac.offline import fit

    run = tmp_path / "fitted"
    run.mkdir()
    for name in ("config.yaml", "checkpoint.pt", "metrics.jsonl"):
        (run / name).write_text(f"the user's {name}\n")
    before = _run_digests(run)
    with pytest.raises(ReplayError, match="holds no episodes"):
        fit(cfg(), tmp_path / "nonexistent", run, overwrite=True)
    assert _run_digests(run) == before


def test_finetune_and_fit_refuse_a_source_that_is_the_destination(tmp_path, capsys):
    Trainer(cfg("train.steps=45"), tmp_path / "R").run()
    before = _run_digests(tmp_path / "R")
    for argv in (["finetune", "--from", str(tmp_path / "R"), "--logdir", str(tmp_path / "R"), "--mode",
                  "finetune", "--overwrite"],
                 ["finetune", "--from", str(tmp_path / "R" / "checkpoint.pt"), "--logdir", str(tmp_path / "R" / "."),
                  "--mode", "finetune", "--overwrite"],
                 ["fit", "--from", str(tmp_path / "R"), "--logdir", str(tmp_path / "R"), "--mode", "finetune",
                  "--data", str(tmp_path), "--overwrite"]):
        with pytest.raises(SystemExit) as refused:              # a usage error: exit 2, as argparse's
            main(argv)
        assert refused.value.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and "--from" in err
    assert _run_digests(tmp_path / "R") == before


def test_collect_never_deletes_a_partial_folder_it_did_not_make(tmp_path):
    from dreamsac.offline import collect

    mine = tmp_path / "ds.partial"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(RunError, match=r"ds\.partial.*not made by `dreamsac collect`"):
        collect("probe:pendulum", tmp_path / "ds", episodes=1, steps=5)
    assert (mine / "thesis.tex").read_text() == "precious" and not (tmp_path / "ds").exists()
    (mine / "thesis.tex").unlink()
    mine.rmdir()
    left = tmp_path / "ds.partial"                                  # collect's own leftover is reused
    left.mkdir()
    (left / ".dreamsac-collect").write_text("x")
    (left / "stale.npz").write_bytes(b"half")
    res = collect("probe:pendulum", tmp_path / "ds", episodes=1, steps=5)
    names = sorted(p.name for p in (tmp_path / "ds").iterdir())
    assert res["episodes"] == 1 and "stale.npz" not in names and ".lock" not in names
    assert ".dreamsac-collect" not in names and not left.exists()


def test_a_planted_lock_symlink_is_refused_not_followed(tmp_path, capsys):
    precious = tmp_path / "precious.txt"
    precious.write_text("my notes")
    run = tmp_path / "RUN"
    run.mkdir()
    (run / ".lock").symlink_to("../precious.txt")
    with pytest.raises(RunError, match=r"\.lock is a symbolic link"):
        RunLock(run)
    assert main(["train", "--logdir", str(run), "--preset", "tiny", "--set", *FAST, "train.steps=45"]) == 2
    assert ".lock" in capsys.readouterr().err
    assert precious.read_text() == "my notes"


# ----------------------------------------------------------------------------- issue 42: no path escapes
def test_a_listing_id_that_is_a_path_is_refused_before_any_file_is_touched(tmp_path):
    run = tmp_path / "run"
    Trainer(cfg("train.steps=45"), run).run()
    victim = tmp_path / "victim.npz"
    np.savez(victim, image=np.zeros((2, 64, 64, 3), np.uint8))
    victim_digest = digest(victim)
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    state["replay"]["episodes"][0][0] = "../../victim"
    ckpt.save_rotating(run / "checkpoint.pt", state)               # a valid checksum: only the id is bad
    with pytest.raises(ReplayError, match="not a plain file name"):
        Trainer(cfg("train.steps=60"), run, resume=True)
    assert not list(tmp_path.glob("victim.partial*")) and digest(victim) == victim_digest


def test_evaluate_refuses_a_symlinked_eval_folder(tmp_path, capsys):
    run = tmp_path / "run"
    Trainer(cfg("train.steps=45"), run).run()
    (tmp_path / "mine").mkdir()
    (run / "eval").symlink_to("../mine")
    assert main(["evaluate", str(run), "--episodes", "1", "--max-steps", "20", "--no-tsne"]) == 2
    err = capsys.readouterr().err
    assert "eval is a symbolic link" in err and len(err.strip().splitlines()) == 1
    assert not list((tmp_path / "mine").iterdir())


def test_overwrite_with_a_symlinked_replay_is_refused_naming_it(tmp_path):
    run = tmp_path / "run"
    Trainer(cfg("train.steps=45"), run).run()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "keep.npz").write_text("x")
    os.rename(run / "replay", tmp_path / "old_replay")
    (run / "replay").symlink_to("../elsewhere")
    with pytest.raises(RunError, match=r"run/replay is a symbolic link"):
        Trainer(cfg("train.steps=45"), run, overwrite=True)
    assert (tmp_path / "elsewhere" / "keep.npz").exists() and (run / "checkpoint.pt").exists()


# ----------------------------------------------------------------------------- issue 42: checksums
def test_a_changed_payload_fails_its_checksum_and_resume_falls_back(tmp_path, capsys):
    ckpt.save_rotating(tmp_path / "c.pt", {"w": torch.ones(3), "n": [1, (2, 3)], "s": "x"})
    assert ckpt.load_checkpoint(tmp_path / "c.pt")["w"].sum() == 3   # loads, checksum verified
    state = torch.load(tmp_path / "c.pt", weights_only=True)
    state["w"][1] = 0.5                                             # a changed value that still unzips
    torch.save(state, tmp_path / "c.pt")
    with pytest.raises(ckpt.CorruptCheckpoint, match="fails its checksum"):
        ckpt.load_checkpoint(tmp_path / "c.pt")

    run = tmp_path / "run"
    Trainer(cfg("train.steps=45", "train.save_every=20"), run).run()
    good_prev = ckpt.load_checkpoint(run / "checkpoint.prev.pt")["counters"]["step"]
    prev_digest = digest(run / "checkpoint.prev.pt")
    data = bytearray((run / "checkpoint.pt").read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = os.urandom(min(4096, len(data) - mid))  # 4 KiB overwritten in the middle
    (run / "checkpoint.pt").write_bytes(bytes(data))
    again = Trainer(cfg("train.steps=60"), run, resume=True)
    out = capsys.readouterr().out
    assert again.step == good_prev and "previous checkpoint" in out and "checkpoint.corrupt.pt" in out
    again.run()
    assert digest(run / "checkpoint.prev.pt") == prev_digest       # the bad file never became the fallback
    assert ckpt.load_checkpoint(run / "checkpoint.pt")["counters"]["step"] == 60


def test_the_finiteness_check_covers_every_tensor_of_the_payload(tmp_path, capsys):
    good = {"agent": {"w": torch.ones(2)}, "counters": {"step": 1}}
    ckpt.save_rotating(tmp_path / "checkpoint.pt", good)
    bad = {"agent": {"w": torch.ones(2)}, "counters": {"step": 2}, "extra": {"x": torch.tensor([float("nan")])}}
    assert "extra.x" in ckpt.nonfinite_message(bad)
    ckpt.save_rotating(tmp_path / "checkpoint.pt", bad)
    state, source = ckpt.load_latest(tmp_path / "checkpoint.pt")
    assert source.name == "checkpoint.prev.pt" and state["counters"]["step"] == 1
    assert "non-finite" in capsys.readouterr().out


def test_a_diverged_actor_stops_the_run_in_one_line_not_a_sampling_traceback(tmp_path, capsys):
    """model.lr=1e30: a finite gradient step makes the actor's weights non-finite, and sampling
    its Normal then fails inside torch; the run stops with one NonFiniteError line instead."""
    rc = main(["train", "--logdir", str(tmp_path / "div"), "--preset", "tiny", "--set", *FAST, "model.lr=1e30",
               "train.steps=400", "train.save_every=0"])
    err = capsys.readouterr().err
    assert rc == 2 and "non-finite" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_an_overwrite_cut_at_any_rename_loses_nothing_of_the_old_run(tmp_path, monkeypatch, capsys):
    """kill -9 (or a failing rename) at every point of setting the old run aside or bringing it
    back: the next command in the directory restores the old run exactly."""
    from dreamsac import rundir

    run = tmp_path / "run"
    Trainer(cfg("train.steps=45"), run).run()
    before = _run_digests(run)
    real = os.rename
    renames = len(holds_run(run)) + 1                                # each entry, then the commit
    for cut in range(1, renames + 1):
        calls = {"n": 0}

        def rename(src, dst, cut=cut):
            calls["n"] += 1
            if calls["n"] == cut:
                raise OSError(16, "Device or resource busy (simulated)", str(src))
            return real(src, dst)

        monkeypatch.setattr(rundir.os, "rename", rename)
        with pytest.raises(OSError, match="simulated"):
            rundir.set_aside(run)                                   # a failed rename: moved back at once
        monkeypatch.setattr(rundir.os, "rename", real)
        assert _run_digests(run) == before, f"set_aside cut at rename {cut}"
    # a kill -9 half-way through the set-aside: entries in .overwritten.new, the rest in place
    (run / ".overwritten.new").mkdir()
    real(run / "config.yaml", run / ".overwritten.new" / "config.yaml")
    real(run / "replay", run / ".overwritten.new" / "replay")
    with RunLock(run):
        rundir.recover(run)
    assert _run_digests(run) == before and "old run is back" in capsys.readouterr().out
    # a kill -9 half-way through the restore, after the new run's files were removed
    rundir.set_aside(run)
    (run / "config.yaml").write_text("the new run's\n")
    rundir.clear_run(run)
    real(run / ".overwritten", run / ".overwritten.new")
    real(run / ".overwritten.new" / "metrics.jsonl", run / "metrics.jsonl")
    with RunLock(run):
        rundir.recover(run)
    assert _run_digests(run) == before
    # a kill -9 while the old run was being deleted: the rest of it goes, the new run stays
    rundir.set_aside(run)
    (run / "config.yaml").write_text("the new run's\n")
    real(run / ".overwritten", run / ".overwritten.trash")
    with RunLock(run):
        rundir.recover(run)
    assert not (run / ".overwritten.trash").exists() and (run / "config.yaml").read_text() == "the new run's\n"


def test_resume_after_a_killed_overwrite_finds_the_old_run(tmp_path, capsys):
    from dreamsac import rundir

    run = tmp_path / "run"
    Trainer(cfg("train.steps=45"), run).run()
    rundir.set_aside(run)                                           # --overwrite's first move, then kill -9
    (run / "config.yaml").write_text("method: dreamerv3\n")
    assert main(["train", "--logdir", str(run), "--resume", "--set", "train.steps=50"]) == 0
    assert "old run is back" in capsys.readouterr().out
    assert ckpt.load_checkpoint(run / "checkpoint.pt")["counters"]["step"] == 50
