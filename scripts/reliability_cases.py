"""A user's bad day, replayed: kills, signals, bad settings, damaged or hostile files, a second
process, a full disk, hostile names. Writes the table of docs/reliability.md.

    python scripts/reliability_cases.py --out docs/reliability.md          # ~10 min on 2 cores
    python scripts/reliability_cases.py --only resume                       # cases whose name has it

Every case runs the real CLI (in this process, or as a subprocess where a signal or a kill is
involved) on the tiny preset and `probe:pendulum`, in a fresh temporary directory, and checks
two things: the outcome (accepted, or refused with exactly one line on stderr and no
traceback), and that nothing the user had was lost or corrupted (checkpoints load and are
finite, counters match the replay and the metrics). A case that fails either is FAILED.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from dreamsac import checkpoint as ckpt
from dreamsac.cli import main

FAST = ["env.name=probe:pendulum", "train.progress=false", "train.prefill=40", "train.log_every=20",
        "env.time_limit=30", "threads=1"]
CASES: list[tuple[str, str, object]] = []  # (group, description, function(tmp) -> (expected, detail))


def case(group: str, text: str):
    def register(fn):
        CASES.append((group, text, fn))
        return fn
    return register


# ----------------------------------------------------------------------------- helpers
def cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(list(argv))
        except SystemExit as exit_:
            code = exit_.code
            rc = code if isinstance(code, int) else 2
            if not isinstance(code, int):
                print(code, file=sys.stderr)
        except Exception as exc:  # a traceback the user would see
            import traceback

            traceback.print_exc(file=err)
            rc = -1
            del exc
    return rc, out.getvalue(), err.getvalue()


def train(logdir: Path, *sets: str, steps: int = 60, method: str = "dreamerv3") -> tuple[int, str, str]:
    return cli("train", "--preset", "tiny", "--method", method, "--logdir", str(logdir), "--set", *FAST,
               f"train.steps={steps}", *sets)


def resume(logdir: Path, *sets: str) -> tuple[int, str, str]:
    return cli("train", "--logdir", str(logdir), "--resume", "--set", *sets)


def spawn(logdir: Path, *sets: str, resume_run: bool = False) -> subprocess.Popen:
    argv = [sys.executable, "-m", "dreamsac.cli", "train", "--logdir", str(logdir)]
    argv += ["--resume", "--set"] if resume_run else ["--preset", "tiny", "--set", *FAST]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(argv + list(sets), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, start_new_session=True)


def wait_for(predicate, timeout: float = 300.0) -> None:
    start = time.time()
    while not predicate():
        if time.time() - start > timeout:
            raise TimeoutError("the condition was not reached in time")
        time.sleep(0.2)


def rows(logdir: Path) -> list[dict]:
    f = logdir / "metrics.jsonl"
    return [json.loads(x) for x in f.read_text().splitlines()] if f.exists() else []


def saved_step(logdir: Path) -> int:
    try:
        return ckpt.load_checkpoint(logdir / "checkpoint.pt")["counters"]["step"]
    except (FileNotFoundError, ckpt.CorruptCheckpoint):
        return -1


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else "-"


def one_line(err: str) -> bool:
    lines = [x for x in err.strip().splitlines() if x.strip()]
    return len(lines) == 1 and "Traceback" not in err


def refused(rc: int, err: str, *words: str) -> tuple[bool, str]:
    ok = rc not in (0, -1) and one_line(err) and all(w.lower() in err.lower() for w in words)
    return ok, f"exit {rc}: {err.strip().splitlines()[-1] if err.strip() else '(no message)'}"


def consistent(logdir: Path) -> tuple[bool, str]:
    """The run directory agrees with its checkpoint: finite weights, replay files = listing,
    metrics rows in order and not past the checkpoint, finished episodes = the counter."""
    state = ckpt.load_checkpoint(logdir / "checkpoint.pt")
    problems = []
    if ckpt.nonfinite_tensors(state["agent"]):
        problems.append("non-finite weights")
    listing = dict(state["replay"].get("episodes", []))
    disk = {f.name.split(".")[0]: len(np.load(f)["is_first"]) for f in (logdir / "replay").glob("*.npz")}
    if disk != listing:
        problems.append(f"replay on disk {sum(disk.values())} steps vs counted {sum(listing.values())}")
    steps = [r["step"] for r in rows(logdir)]
    if steps != sorted(set(steps)) or (steps and steps[-1] > state["counters"]["step"]):
        problems.append("metrics rows repeat or pass the checkpoint")
    done = sum(bool(np.load(f)["is_last"][-1]) for f in (logdir / "replay").glob("*.npz"))
    if done != state["counters"]["episodes"]:
        problems.append(f"{done} finished episodes on disk vs {state['counters']['episodes']} counted")
    return not problems, "; ".join(problems) or f"consistent at step {state['counters']['step']}"


def resume_consistent(run: Path, more: int) -> tuple[bool, str]:
    """Resume `run` for `more` agent steps past its checkpoint; did it work, and does the run
    directory then agree with its checkpoint?"""
    rc, _, _ = resume(run, f"train.steps={saved_step(run) + more}")
    ok, detail = consistent(run) if rc == 0 else (False, "")
    return rc == 0 and ok, f"exit {rc}; {detail}"


def base_run(tmp: Path, steps: int = 60, *sets: str) -> Path:
    run = tmp / "run"
    rc, _, err = train(run, "train.save_every=20", *sets, steps=steps)
    if rc != 0:
        raise RuntimeError(f"the base run failed: {err}")
    return run


# ----------------------------------------------------------------------------- settings
BAD_SETTINGS = [("replay.batch=0", "replay.batch"), ("replay.length=0", "replay.length"),
                ("replay.capacity=0", "replay.capacity"), ("train.steps=0", "train.steps"),
                ("train.train_ratio=0", "train_ratio"), ("dreamsac.dt=0", "dreamsac.dt"),
                ("dreamsac.dt=nan", "dreamsac.dt"), ("dreamsac.dt=inf", "dreamsac.dt"),
                ("model.lr=-1", "model.lr"), ("model.lr=nan", "model.lr"),
                ("behavior.discount=1.5", "discount"), ("behavior.lam=-0.1", "lam"),
                ("env.size=0", "env.size"), ("env.size=48", "power of two"), ("env.num_envs=0", "num_envs"),
                ("train.stepz=1", "unknown config key"), ("train.steps=abc", "expects int"),
                ("method=dreamsax", "unknown method"), ("behavior.actor_grad=backprop", "actor_grad"),
                ("behavior.min_std=2", "min_std"), ("explore.target_ema=2", "target_ema"),
                ("dreamsac.vr_frames=0", "vr_frames"), ("model.loss_scales.image=-1", "image")]
for _setting, _word in BAD_SETTINGS:
    def _bad(tmp, setting=_setting, word=_word):
        rc, _, err = train(tmp / "run", setting, method="dreamsac")
        ok, detail = refused(rc, err, word)
        return ok and not (tmp / "run" / "checkpoint.pt").exists(), detail
    case("settings", f"`--set {_setting}`")(_bad)


@case("settings", "`--preset nope`")
def _(tmp):
    return refused(*cli("train", "--preset", "nope", "--logdir", str(tmp / "r"))[::2], "unknown preset")


@case("settings", "`--env nope:x`")
def _(tmp):
    rc, _, err = train(tmp / "r", "env.name=nope:x")
    return refused(rc, err, "nope:x")


# ----------------------------------------------------------------------------- fresh runs
@case("fresh", "a fresh `train` into a directory that holds a run")
def _(tmp):
    run = base_run(tmp)
    before = digest(run / "checkpoint.pt")
    ok, detail = refused(*train(run, "env.name=probe:spring")[::2], "already holds a run")
    return ok and digest(run / "checkpoint.pt") == before, detail


@case("fresh", "`--overwrite` replaces the old run (nothing of it is adopted)")
def _(tmp):
    run = base_run(tmp)
    rc, _, err = cli("train", "--preset", "tiny", "--logdir", str(run), "--overwrite", "--set", *FAST,
                     "env.name=probe:spring", "train.steps=45")
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    ok = rc == 0 and state["config"]["env"]["name"] == "probe:spring" and state["replay"]["total_added"] == 46
    return ok and consistent(run)[0], f"exit {rc}; {consistent(run)[1]}"


@case("fresh", "`--resume --overwrite` together")
def _(tmp):
    run = base_run(tmp)
    return refused(*cli("train", "--logdir", str(run), "--resume", "--overwrite")[::2], "contradict")


@case("fresh", "`--logdir` is an existing file")
def _(tmp):
    (tmp / "afile").write_text("x")
    return refused(*train(tmp / "afile")[::2])


@case("fresh", "`--resume` of a directory with no run")
def _(tmp):
    return refused(*resume(tmp / "none")[::2], "nothing to resume")


# ----------------------------------------------------------------------------- resume
@case("resume", "`--resume --set replay.batch=2 replay.length=8 threads=1` (a repair)")
def _(tmp):
    run = base_run(tmp)
    rc, _, err = resume(run, "replay.batch=2", "replay.length=8", "threads=1", "train.steps=70")
    return rc == 0 and consistent(run)[0], f"exit {rc}; {consistent(run)[1]}"


@case("resume", "`--resume --set model.deter=8` (would not fit the weights)")
def _(tmp):
    run = base_run(tmp)
    return refused(*resume(run, "model.deter=8")[::2], "cannot change model.deter")


@case("resume", "`--resume --set replay.batch=0`")
def _(tmp):
    run = base_run(tmp)
    return refused(*resume(run, "replay.batch=0")[::2], "replay.batch")


@case("resume", "`--resume --env ...` (the run keeps its environment)")
def _(tmp):
    run = base_run(tmp)
    return refused(*cli("train", "--logdir", str(run), "--resume", "--env", "probe:spring")[::2], "keeps its saved")


def _damage(tmp, how: str):
    run = base_run(tmp)
    f = run / "checkpoint.pt"
    if how == "garbage":
        f.write_bytes(b"not a checkpoint")
    elif how == "truncated":
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    elif how == "nan":
        state = ckpt.load_checkpoint(f)
        next(iter(state["agent"].values())).fill_(float("nan"))
        torch.save(state, f)
    elif how == "deleted":
        f.unlink()
    rc, out, err = resume(run, "train.steps=80")
    ok = rc == 0 and "previous checkpoint" in out + err and consistent(run)[0]
    return ok, f"exit {rc}; {consistent(run)[1] if rc == 0 else err.strip()}"


for _how in ("garbage", "truncated", "nan", "deleted"):
    case("resume", {"garbage": "checkpoint.pt overwritten with garbage", "truncated": "checkpoint.pt cut in half",
                    "nan": "checkpoint.pt holds NaN weights", "deleted": "checkpoint.pt deleted (prev kept)"}[_how]
         + ": resume falls back to checkpoint.prev.pt")(lambda tmp, how=_how: _damage(tmp, how))


@case("resume", "both checkpoints unreadable")
def _(tmp):
    run = base_run(tmp)
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        (run / name).write_bytes(b"x")
    return refused(*resume(run)[::2], "no usable checkpoint")


@case("resume", "a checkpoint that holds a pickled object (hostile)")
def _(tmp):
    run = base_run(tmp)
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        torch.save({"agent": {}, "evil": Path("/etc/passwd")}, run / name)
    return refused(*resume(run)[::2], "checkpoint")


def _config_damage(tmp, text: str | None, word: str):
    run = base_run(tmp)
    if text is None:
        (run / "config.yaml").unlink()
    else:
        (run / "config.yaml").write_text(text)
    return refused(*resume(run)[::2], word)


for _text, _word, _what in (("model: [unclosed\n", "YAML", "is not valid YAML"),
                            ("!!python/object/apply:os.system ['echo pwned']\n", "config.yaml",
                             "holds a Python object tag (hostile)"),
                            ("- 1\n- 2\n", "config.yaml", "is a list"),
                            (None, "config.yaml", "deleted")):
    case("resume", f"config.yaml {_what}")(lambda tmp, text=_text, word=_word: _config_damage(tmp, text, word))


def _replay_damage(tmp, how: str):
    run = base_run(tmp)
    files = sorted((run / "replay").glob("*.npz"))
    f = files[0]
    if how == "text":
        f.write_text("hello")
        word = "not an .npz"
    elif how == "float64":
        data = dict(np.load(f))
        data["image"] = data["image"].astype(np.float64)
        np.savez(f, **data)
        word = "uint8"
    elif how == "nan":
        data = dict(np.load(f))
        data["reward"][:] = np.nan
        np.savez(f, **data)
        word = "non-finite"
    elif how == "pickle":
        data = dict(np.load(f))
        data["image"] = np.array([object()] * len(data["image"]), dtype=object)
        np.savez(f, **data)
        word = "not a DreamSAC episode"
    else:
        f.unlink()
        word = "missing"
    rc, _, err = resume(run)
    return refused(rc, err, word, f.name.split(".")[0])


for _how, _text in (("text", "a replay file replaced by a text file"), ("float64", "a replay file with float64 images"),
                    ("nan", "a replay file with NaN rewards"), ("pickle", "a replay file holding a pickled object"),
                    ("missing", "a replay file the checkpoint counts was deleted")):
    case("resume", _text + " (the error names the file)")(lambda tmp, how=_how: _replay_damage(tmp, how))


@case("resume", "leftover .tmp files of an interrupted write")
def _(tmp):
    run = base_run(tmp)
    (run / ".checkpoint.pt.x1.tmp").write_bytes(b"x" * 1000)
    (run / "replay" / ".abc.npz.y2.tmp").write_bytes(b"x")
    rc, _, _ = resume(run, "train.steps=70")
    return rc == 0 and not list(run.rglob(".*.tmp")), f"exit {rc}; leftovers {len(list(run.rglob('.*.tmp')))}"


@case("resume", "metrics.jsonl rows past the checkpoint and a cut line")
def _(tmp):
    run = base_run(tmp)
    with open(run / "metrics.jsonl", "a") as fh:
        fh.write(json.dumps({"step": 10_000}) + "\n{\"step\": 1")
    rc, _, _ = resume(run, "train.steps=70")
    return rc == 0 and consistent(run)[0], f"exit {rc}; {consistent(run)[1]}"


# ----------------------------------------------------------------------------- signals, kills, locks
def _signal(tmp, sig: int, code: int):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000")
    wait_for(lambda: len(rows(run)) >= 3)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    step = saved_step(run)
    ok = proc.returncode == code and f"interrupted at step {step}" in err and "done:" not in err
    ok = ok and "Traceback" not in err
    resumed, detail = resume_consistent(run, 5)
    return ok and resumed, f"exit {proc.returncode}; then {detail}"


for _sig, _code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
    case("signals", f"{_sig.name}: checkpoint, exit {_code}, 'interrupted at step N', resumable")(
        lambda tmp, sig=_sig, code=_code: _signal(tmp, sig, code))


@case("signals", "Ctrl-C (SIGINT to the process group) with num_envs=2")
def _(tmp):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000", "env.num_envs=2")
    wait_for(lambda: len(rows(run)) >= 2)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal does: parent and env workers alike
    _, err = proc.communicate(timeout=120)
    ok = proc.returncode == 130 and "BrokenPipe" not in err and "Traceback" not in err
    return ok, f"exit {proc.returncode}; {'quiet' if ok else err.strip()[-200:]}"


@case("signals", "kill -9 after a checkpoint, then resume")
def _(tmp):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000", "train.save_every=25")
    wait_for(lambda: saved_step(run) >= 50)
    wait_for(lambda: max((r["step"] for r in rows(run)), default=0) > saved_step(run) + 5)
    proc.kill()
    proc.wait()
    return resume_consistent(run, 30)


@case("signals", "five kill -9 with save_every=3, then resume")
def _(tmp):
    run = tmp / "run"
    for i in range(5):
        proc = spawn(run, *(["train.steps=100000", "train.save_every=3"] if i == 0 else ["train.steps=100000"]),
                     resume_run=i > 0)
        target = max(saved_step(run), 0) + 40
        wait_for(lambda: saved_step(run) >= target)
        proc.kill()
        proc.wait()
    return resume_consistent(run, 10)


@case("locks", "a second `train` into a running run's directory")
def _(tmp):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000", "train.save_every=20")
    wait_for(lambda: saved_step(run) > 0)
    ok, detail = refused(*train(run)[::2], "in use by PID")
    ok2, _ = refused(*resume(run)[::2], "in use by PID")
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    return ok and ok2 and consistent(run)[0], detail


@case("locks", "a stale lock of a killed run does not block")
def _(tmp):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000", "train.save_every=20")
    wait_for(lambda: saved_step(run) >= 40)
    proc.kill()
    proc.wait()
    rc, _, err = resume(run, f"train.steps={saved_step(run) + 5}")
    return rc == 0, f"exit {rc} {err.strip()[-120:]}"


# ----------------------------------------------------------------------------- non-finite, disk
@case("non-finite", "training diverges (model.lr=1e30): steps skipped, then a clear stop")
def _(tmp):
    run = base_run(tmp)
    before = digest(run / "checkpoint.pt")
    rc, _, err = cli("train", "--logdir", str(tmp / "div"), "--preset", "tiny", "--set", *FAST, "model.lr=1e30",
                     "train.steps=400", "train.save_every=0")
    ok, detail = refused(rc, err, "non-finite")
    state_ok = not (tmp / "div" / "checkpoint.pt").exists() or not ckpt.nonfinite_tensors(
        ckpt.load_checkpoint(tmp / "div" / "checkpoint.pt")["agent"])
    return ok and state_ok and digest(run / "checkpoint.pt") == before, detail


@contextlib.contextmanager
def small_disk(tmp: Path):
    """A 40 MB tmpfs at tmp/small (None where this user cannot mount one), unmounted after."""
    mnt = tmp / "small"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.call(["mount", "-t", "tmpfs", "-o", "size=40m", "tmpfs", str(mnt)],
                                            stderr=subprocess.DEVNULL):
        yield None
        return
    try:
        yield mnt
    finally:
        subprocess.call(["umount", "-l", str(mnt)])


NO_TMPFS = (None, "skipped: needs root to mount a small tmpfs")


@case("disk", "the disk fills up at a checkpoint")
def _(tmp):
    with small_disk(tmp) as mnt:
        if mnt is None:
            return NO_TMPFS
        run = mnt / "run"
        rc, _, err = train(run, "train.save_every=20")
        good = digest(run / "checkpoint.pt")
        free = shutil.disk_usage(mnt).free
        (mnt / "filler").write_bytes(b"\0" * max(free - 200_000, 0))
        rc, _, err = resume(run, "train.steps=80")
        ok, detail = refused(rc, err, "disk full")
        (mnt / "filler").unlink()
        kept = digest(run / "checkpoint.pt") == good or not ckpt.nonfinite_tensors(
            ckpt.load_latest(run / "checkpoint.pt", echo=lambda *_: None)[0]["agent"])
        return ok and kept, detail


@case("files", "run files are 0644 under umask 022 (not 0600)")
def _(tmp):
    old = os.umask(0o022)
    try:
        run = base_run(tmp)
    finally:
        os.umask(old)
    modes = {oct(f.stat().st_mode & 0o777) for f in [run / "checkpoint.pt", run / "config.yaml",
                                                    *(run / "replay").glob("*.npz")]}
    return modes == {"0o644"}, ", ".join(sorted(modes))


# ----------------------------------------------------------------------------- reports, evaluate, sweep
def _fake_run(path: Path, cfg_text: str) -> None:
    path.mkdir(parents=True)
    (path / "checkpoint.pt").write_bytes(b"x")
    (path / "config.yaml").write_text(cfg_text)
    (path / "metrics.jsonl").write_text("".join(json.dumps({"step": s, "eval/return_mean": 1.0 * s}) + "\n"
                                                for s in (10, 20)))


@case("report", "task and variant names with ../ and HTML")
def _(tmp):
    _fake_run(tmp / "runs" / "a", json.dumps({"method": "dreamerv3", "env": {"name": "dmc:../../../x",
                                                                             "variant": "../y"}}))
    _fake_run(tmp / "runs" / "b", json.dumps({"method": "dreamerv3", "env": {"name": "<img src=x onerror=alert(1)>"}}))
    before = set(tmp.rglob("*"))
    rc, _, err = cli("report", str(tmp / "runs"), "--out", str(tmp / "out"))
    created = set(tmp.rglob("*")) - before
    inside = all(tmp / "out" in p.parents or p == tmp / "out" for p in created)
    md = (tmp / "out" / "report.md").read_text() if rc == 0 else ""
    return rc == 0 and inside and "<img" not in md, f"exit {rc}; {len(created)} files, all under --out: {inside}"


@case("report", "one malformed run folder among good ones")
def _(tmp):
    _fake_run(tmp / "runs" / "good", json.dumps({"method": "dreamerv3", "env": {"name": "probe:pendulum"}}))
    _fake_run(tmp / "runs" / "bad", "method: [unclosed")
    _fake_run(tmp / "runs" / "bad2", json.dumps({"method": "dreamerv3", "seed": "x"}))
    rc, _, err = cli("report", str(tmp / "runs"), "--out", str(tmp / "out"))
    return rc == 0 and "skipping" in err and (tmp / "out" / "report.html").exists(), f"exit {rc}; {err.count('skipping')} skipped"


@case("report", "a folder with no runs")
def _(tmp):
    (tmp / "empty").mkdir()
    return refused(*cli("report", str(tmp / "empty"), "--out", str(tmp / "o"))[::2], "no runs")


@case("evaluate", "`evaluate` of a folder that is not a run")
def _(tmp):
    (tmp / "x").mkdir()
    return refused(*cli("evaluate", str(tmp / "x"))[::2], "not a run directory")


@case("sweep", "a sweep job stopped by SIGTERM is 'interrupted', then resumed")
def _(tmp):
    from dreamsac import sweep

    run = tmp / "root" / "job"
    job = sweep.Job(id="job", argv=["train", "--preset", "tiny", "--logdir", str(run), "--set", *FAST,
                                    "train.steps=100000"], run=run)
    real_call = subprocess.call

    def call_and_stop(argv, **kwargs):  # run the real job, SIGTERM it once it has logged
        proc = subprocess.Popen(argv, **kwargs)
        wait_for(lambda: len(rows(run)) >= 2)
        proc.send_signal(signal.SIGTERM)
        return proc.wait()

    sweep.subprocess.call = call_and_stop
    try:
        first = sweep.run_job(job, str(tmp / "root"), 1)
    finally:
        sweep.subprocess.call = real_call
    seen = {}
    sweep.subprocess.call = lambda argv, **kw: seen.setdefault("argv", argv) and real_call(
        argv + ["--set", f"train.steps={saved_step(run) + 5}"], **kw)
    try:
        second = sweep.run_job(job, str(tmp / "root"), 1)
    finally:
        sweep.subprocess.call = real_call
    ok = first["status"] == "interrupted" and first["rc"] == 143 and "--resume" in seen.get("argv", []) \
        and second["status"] == "done"
    return ok, f"first {first['status']} (exit {first['rc']}), then {second['status']} with --resume"


@case("offline", "`fit` on a folder with no episodes")
def _(tmp):
    (tmp / "empty").mkdir()
    return refused(*cli("fit", "--data", str(tmp / "empty"), "--logdir", str(tmp / "r"), "--preset", "tiny",
                        "--set", *FAST)[::2], "no episodes")


@case("offline", "`fit` on images of another size than env.size")
def _(tmp):
    rc, _, err = cli("collect", "--env", "probe:pendulum", "--out", str(tmp / "d"), "--episodes", "1",
                     "--steps", "20", "--size", "32")
    ok, detail = refused(*cli("fit", "--data", str(tmp / "d"), "--logdir", str(tmp / "r"), "--preset", "tiny",
                              "--set", *FAST)[::2], "env.size=32")
    return rc == 0 and ok, detail


@case("offline", "`collect` into a folder that already holds episodes")
def _(tmp):
    args = ["collect", "--env", "probe:pendulum", "--out", str(tmp / "d"), "--episodes", "1", "--steps", "10"]
    rc, _, _ = cli(*args)
    before = sorted(p.name for p in (tmp / "d").iterdir())
    ok, detail = refused(*cli(*args)[::2], "already holds episodes")
    return rc == 0 and ok and sorted(p.name for p in (tmp / "d").iterdir()) == before, detail


# ----------------------------------------------------------------------------- issue 42: nothing deleted first
def tree(d: Path) -> dict:
    """{relative path: sha256} of every file under d but the lock: what a user would lose."""
    return {p.relative_to(d).as_posix(): digest(p) for p in sorted(d.rglob("*")) if p.is_file() and p.name != ".lock"}


def dataset(tmp: Path, name: str = "d", episodes: int = 2) -> Path:
    out = tmp / name
    rc, _, err = cli("collect", "--env", "probe:pendulum", "--out", str(out), "--episodes", str(episodes),
                     "--steps", "30")
    if rc != 0:
        raise RuntimeError(f"collect failed: {err}")
    return out


def fitted(tmp: Path, data: Path) -> Path:
    run = tmp / "fitted"
    rc, _, err = cli("fit", "--data", str(data), "--logdir", str(run), "--preset", "tiny", "--set", *FAST,
                     "replay.length=8", "train.updates=4", "train.log_every=2", "train.save_every=2")
    if rc != 0:
        raise RuntimeError(f"fit failed: {err}")
    return run


@case("data loss", "`train --overwrite --set model.units=1000000000000` (the new model cannot be built)")
def _(tmp):
    run = base_run(tmp)
    before = tree(run)
    ok, detail = refused(*cli("train", "--preset", "tiny", "--logdir", str(run), "--overwrite", "--set", *FAST,
                              "model.units=1000000000000")[::2])
    return ok and tree(run) == before, detail + ("" if tree(run) == before else "; the old run changed")


@case("data loss", "`fit --overwrite --data /nonexistent` into a fitted run")
def _(tmp):
    run = fitted(tmp, dataset(tmp))
    before = tree(run)
    ok, detail = refused(*cli("fit", "--data", str(tmp / "nonexistent"), "--logdir", str(run), "--overwrite",
                              "--preset", "tiny", "--set", *FAST)[::2], "no episodes")
    return ok and tree(run) == before, detail


@case("data loss", "`finetune --from R --logdir R --overwrite` (source = destination)")
def _(tmp):
    run = base_run(tmp, 60, "method=dreamsac")
    before = tree(run)
    ok, detail = refused(*cli("finetune", "--from", str(run), "--logdir", str(run), "--mode", "finetune",
                              "--overwrite")[::2], "--from")
    return ok and tree(run) == before, detail


@case("data loss", "`collect --out ds` beside a user's own folder `ds.partial/`")
def _(tmp):
    mine = tmp / "ds.partial"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    ok, detail = refused(*cli("collect", "--env", "probe:pendulum", "--out", str(tmp / "ds"), "--episodes", "1",
                              "--steps", "5")[::2], "not made by")
    return ok and (mine / "thesis.tex").read_text() == "precious", detail


@case("data loss", "a planted symlink `RUN/.lock -> ../precious.txt`, then `train --logdir RUN`")
def _(tmp):
    (tmp / "precious.txt").write_text("my notes")
    (tmp / "RUN").mkdir()
    (tmp / "RUN" / ".lock").symlink_to("../precious.txt")
    ok, detail = refused(*train(tmp / "RUN")[::2], "symbolic link")
    return ok and (tmp / "precious.txt").read_text() == "my notes", detail


def _sigterm_at_start(run: Path, marker: str, *flags: str) -> tuple[int, str]:
    """Start `train` in a subprocess, send SIGTERM as soon as RUN/marker exists (during its
    start-up), and return (exit code, stderr)."""
    argv = [sys.executable, "-m", "dreamsac.cli", "train", "--logdir", str(run), *flags, "--preset", "tiny",
            "--set", *FAST, "train.steps=60"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}, start_new_session=True)
    wait_for(lambda: (run / marker).exists() or proc.poll() is not None, timeout=120)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@case("data loss", "SIGTERM while an `--overwrite` run starts: the old run is kept")
def _(tmp):
    run = base_run(tmp)
    before = tree(run)
    rc, err = _sigterm_at_start(run, ".overwritten", "--overwrite")
    kept = tree(run) == before and not (run / ".overwritten").exists()
    return rc == 143 and one_line(err) and kept, f"exit {rc}: {err.strip()[-160:]}; old run {'kept' if kept else 'CHANGED'}"


@case("data loss", "SIGTERM during a fresh run's start-up: nothing to --overwrite afterwards")
def _(tmp):
    from dreamsac.rundir import holds_run

    run = tmp / "run"
    rc, err = _sigterm_at_start(run, "config.yaml")
    if (run / "checkpoint.pt").exists():
        return None, f"skipped: the signal came after the start (exit {rc}, a checkpoint was written)"
    left = holds_run(run)
    again = train(run)[0]                             # a fresh train into it, without --overwrite
    ok = rc == 143 and one_line(err) and not left and again == 0
    return ok, f"exit {rc}: {err.strip()[-120:]}; left {left or 'nothing'}; a new train then exits {again}"


# ----------------------------------------------------------------------------- issue 42: no path escapes
@case("paths", "a checkpoint whose replay listing names episode `../../victim`")
def _(tmp):
    run = base_run(tmp)
    np.savez(tmp / "victim.npz", image=np.zeros((2, 64, 64, 3), np.uint8))
    before = digest(tmp / "victim.npz")
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    state["replay"]["episodes"][0][0] = "../../victim"
    ckpt.save_rotating(run / "checkpoint.pt", state)   # a valid checksum: only the name is hostile
    ok, detail = refused(*resume(run, "train.steps=80")[::2], "not a plain file name")
    return ok and digest(tmp / "victim.npz") == before and not list(tmp.glob("victim.partial*")), detail


@case("paths", "a planted symlink `RUN/eval -> ../mine`, then `evaluate RUN`")
def _(tmp):
    run = base_run(tmp)
    (tmp / "mine").mkdir()
    (run / "eval").symlink_to("../mine")
    ok, detail = refused(*cli("evaluate", str(run), "--episodes", "1", "--max-steps", "20", "--no-tsne")[::2],
                         "symbolic link")
    return ok and not list((tmp / "mine").iterdir()), detail


@case("paths", "`--overwrite` with a symlinked `replay/`")
def _(tmp):
    run = base_run(tmp)
    (tmp / "elsewhere").mkdir()
    (tmp / "elsewhere" / "keep.npz").write_text("x")
    shutil.rmtree(run / "replay")
    (run / "replay").symlink_to("../elsewhere")
    ok, detail = refused(*cli("train", "--preset", "tiny", "--logdir", str(run), "--overwrite", "--set", *FAST)[::2],
                         "replay is a symbolic link")
    return ok and (tmp / "elsewhere" / "keep.npz").exists(), detail


# ----------------------------------------------------------------------------- issue 42: checksums
@case("checksum", "4 KiB overwritten in the middle of checkpoint.pt: resume falls back, and the next save keeps prev")
def _(tmp):
    run = base_run(tmp)
    prev = digest(run / "checkpoint.prev.pt")
    data = bytearray((run / "checkpoint.pt").read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = bytes(min(4096, len(data) - mid))
    (run / "checkpoint.pt").write_bytes(bytes(data))
    rc, out, err = resume(run, "train.steps=80", "train.save_every=0")  # one save, at the end: the rotation
    fell_back = "previous checkpoint" in out + err
    ok = rc == 0 and fell_back and digest(run / "checkpoint.prev.pt") == prev and consistent(run)[0]
    return ok, (f"exit {rc}; fell back: {fell_back}; prev kept: {digest(run / 'checkpoint.prev.pt') == prev}; "
                f"{consistent(run)[1] if rc == 0 else err.strip()}")


@case("checksum", "a NaN in a tensor outside the weights (the optimiser's state) of checkpoint.pt")
def _(tmp):
    run = base_run(tmp)
    state = ckpt.load_checkpoint(run / "checkpoint.pt")
    opt = next(iter(state["optimizers"].values()))["state"]
    next(t for t in next(iter(opt.values())).values() if t.is_floating_point() and t.numel() > 1).fill_(float("nan"))
    ckpt.save_rotating(run / "checkpoint.pt", state)
    rc, out, err = resume(run, "train.steps=80")
    return rc == 0 and "non-finite" in out + err and consistent(run)[0], f"exit {rc}; {(out + err).strip()[:160]}"


# ----------------------------------------------------------------------------- issue 42: signals to a sweep
def _sweep_signal(tmp, sig: int, code: int):
    grid = tmp / "grid.yaml"
    grid.write_text(json.dumps({"name": "signals", "root": str(tmp / "root"), "tasks": ["probe:pendulum"],
                                "seeds": [0], "phases": ["train"], "preset": ["tiny"],
                                "set": [*FAST, "train.steps=100000"], "methods": {"A": {"method": "dreamerv3"}}}))
    argv = [sys.executable, "-m", "dreamsac.cli", "sweep", str(grid), "--local"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"}, start_new_session=True)
    wait_for(lambda: any(len(rows(m.parent)) >= 1 for m in (tmp / "root").rglob("metrics.jsonl"))
             or proc.poll() is not None, timeout=300)
    if proc.poll() is not None:
        return False, f"the sweep ended before the signal: exit {proc.returncode}: {proc.stderr.read()[-200:]}"
    os.kill(proc.pid, sig)                            # the parent alone, not its group
    _, err = proc.communicate(timeout=300)
    status = [json.loads(f.read_text()).get("status") for f in (tmp / "root").rglob("*.json") if "_status" in str(f)]
    orphans = subprocess.run(["pgrep", "-f", str(tmp / "root")], capture_output=True, text=True).stdout.split()
    ok = proc.returncode == code and "interrupted" in status and not orphans and "Traceback" not in err
    return ok, f"exit {proc.returncode}; status {status}; orphans {len(orphans)}; {err.strip()[-120:]}"


case("signals", "SIGTERM to the `sweep --local` parent alone")(lambda tmp: _sweep_signal(tmp, signal.SIGTERM, 143))
case("signals", "SIGINT to the `sweep --local` parent alone")(lambda tmp: _sweep_signal(tmp, signal.SIGINT, 130))


@case("signals", "a double Ctrl-C (two SIGINTs to the group) during a run")
def _(tmp):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000")
    wait_for(lambda: len(rows(run)) >= 1 or proc.poll() is not None)
    os.killpg(proc.pid, signal.SIGINT)
    time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    return proc.returncode == 130 and "Traceback" not in err, f"exit {proc.returncode}: {err.strip()[-160:]}"


# ----------------------------------------------------------------------------- issue 42: untidy -> one line
UNTIDY = [("`--set train.steps=5 train.steps.x=1`", ["train", "--set", "train.steps=5", "train.steps.x=1"], "train.steps"),
          ("`--seed 2**70`", ["train", "--seed", str(2 ** 70)], "seed"),
          ("`--seed -1`", ["train", "--seed", "-1"], "seed"),
          ("`--device tpu9`", ["train", "--device", "tpu9"], "device"),
          ("`--set model.units=1e12`", ["train", "--set", "model.units=1e12"], "model"),
          ("`config --set env.name=probe:nope`", ["config", "--set", "env.name=probe:nope"], "probe:nope")]
for _text, _argv, _word in UNTIDY:
    def _untidy(tmp, argv=_argv, word=_word):
        if argv[0] == "train":
            argv = [*argv[:1], "--preset", "tiny", "--logdir", str(tmp / "r"), *argv[1:]]
        rc, _, err = cli(*argv)
        ok, detail = refused(rc, err, word)
        return ok and rc == 2 and not (tmp / "r" / "checkpoint.pt").exists(), detail
    case("untidy", _text)(_untidy)


@case("untidy", "`--device cuda` on a machine without CUDA")
def _(tmp):
    if torch.cuda.is_available():
        return None, "skipped: this machine has CUDA"
    rc, _, err = cli("train", "--preset", "tiny", "--logdir", str(tmp / "r"), "--device", "cuda")
    ok, detail = refused(rc, err, "cuda")
    return ok and rc == 2, detail


for _what, _args in (("`--episodes 0`", ["--episodes", "0"]), ("`--episodes -1`", ["--episodes", "-1"]),
                     ("`--size 0`", ["--size", "0"]), ("`--size 10`", ["--size", "10"]), ("`--steps 0`", ["--steps", "0"])):
    def _collect_range(tmp, args=_args):
        rc, _, err = cli("collect", "--env", "probe:pendulum", "--out", str(tmp / "d"), *args)
        ok, detail = refused(rc, err, args[0])
        return ok and rc == 2 and not (tmp / "d").exists(), detail
    case("untidy", f"`collect` {_what}")(_collect_range)


@case("untidy", "`evaluate --horizons 0 -5`")
def _(tmp):
    run = base_run(tmp)
    ok, detail = refused(*cli("evaluate", str(run), "--horizons", "0", "-5")[::2], "horizons")
    return ok and not (run / "eval").exists(), detail


def _fit_data_damage(tmp, how: str):
    data = dataset(tmp)
    f = sorted(data.glob("*.npz"))[-1]
    steps = dict(np.load(f))
    if how == "string actions":
        steps["action"] = steps["action"].astype(str)
    elif how == "mixed action sizes":
        steps["action"] = np.zeros((len(steps["action"]), 3), np.float32)
    else:
        steps["is_first"] = steps["is_first"].astype(str)
    np.savez(f, **steps)
    return refused(*cli("fit", "--data", str(data), "--logdir", str(tmp / "r"), "--preset", "tiny",
                        "--set", *FAST, "replay.length=8", "train.updates=2")[::2], f.name)


for _how in ("string actions", "mixed action sizes", "string is_first"):
    case("untidy", f"`fit` data with {_how}")(lambda tmp, how=_how: _fit_data_damage(tmp, how))


@case("untidy", "`fit --resume` with a garbage offline.json")
def _(tmp):
    run = fitted(tmp, dataset(tmp))
    (run / "offline.json").write_text("{not json")
    return refused(*cli("fit", "--logdir", str(run), "--resume")[::2], "offline.json")


@case("untidy", "a grid with `seeds: [zero]`")
def _(tmp):
    grid = tmp / "grid.yaml"
    grid.write_text("root: out\ntasks: [probe:pendulum]\nmethods: [dreamerv3]\nseeds: [zero]\n"
                    "stages: [{kind: train, steps: 10}]\n")
    rc, _, err = cli("sweep", str(grid), "--local", "--dry-run")
    ok, detail = refused(rc, err, "seeds")
    return ok and "grid.yaml" in err, detail


@case("untidy", "`--resume` with a replay file whose actions have the wrong size")
def _(tmp):
    run = base_run(tmp)
    f = next((run / "replay").glob("*.npz"))
    steps = dict(np.load(f))
    steps["action"] = np.zeros((len(steps["action"]), 4), np.float32)
    np.savez(f, **steps)
    return refused(*resume(run, "train.steps=80")[::2], f.name.split(".")[0])


@case("untidy", "a bad value in config.yaml (`train.steps: banana`) names config.yaml")
def _(tmp):
    run = base_run(tmp)
    text = (run / "config.yaml").read_text().replace("steps: 60", "steps: banana", 1)
    (run / "config.yaml").write_text(text)
    return refused(*resume(run)[::2], "config.yaml", "train.steps")


@case("untidy", "`--resume` of a running run that has no checkpoint yet says 'in use'")
def _(tmp):
    run = tmp / "run"
    proc = spawn(run, "train.steps=100000", "train.save_every=0")
    try:
        wait_for(lambda: (run / "config.yaml").exists() or proc.poll() is not None)
        return refused(*resume(run)[::2], "in use")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@case("untidy", "the disk fills up before the first checkpoint: the message does not say resume")
def _(tmp):
    with small_disk(tmp) as mnt:
        if mnt is None:
            return NO_TMPFS
        run = mnt / "run"
        run.mkdir()
        free = shutil.disk_usage(mnt).free
        (mnt / "filler").write_bytes(b"\0" * max(free - 300_000, 0))
        rc, _, err = train(run, "train.save_every=0")
        ok, detail = refused(rc, err, "disk full")
        return ok and "overwrite" in err and "and resume" not in err, detail


# ----------------------------------------------------------------------------- main
def main_(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, help="write the Markdown table here (e.g. docs/reliability.md)")
    p.add_argument("--json", type=Path, help="also write the results as JSON")
    p.add_argument("--only", help="run the cases whose group or text contains this")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    results = []
    for group, text, fn in CASES:
        if args.only and args.only not in group and args.only not in text:
            continue
        tmp = Path(tempfile.mkdtemp(prefix="dreamsac-case-"))
        start = time.time()
        try:
            ok, detail = fn(tmp)
        except Exception as err:  # the case itself broke: that is a failure too
            ok, detail = False, f"{type(err).__name__}: {err}"
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        outcome = "skipped" if ok is None else "holds" if ok else "FAILED"
        results.append({"group": group, "case": text, "outcome": outcome, "detail": str(detail)[:300],
                        "seconds": round(time.time() - start, 1)})
        print(f"{outcome:8s} {group:10s} {text} -- {str(detail)[:160]}", flush=True)
    held = sum(r["outcome"] == "holds" for r in results)
    failed = sum(r["outcome"] == "FAILED" for r in results)
    print(f"{held} hold, {failed} failed, {len(results) - held - failed} skipped")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    if args.out:
        write_doc(args.out, results)
    return 1 if failed else 0


def write_doc(path: Path, results: list[dict]) -> None:
    text = path.read_text() if path.exists() else ""
    marker = "<!-- cases -->"
    head = text.split(marker)[0] if marker in text else text
    def cell(s: str) -> str:
        return s.replace("|", "\\|").replace("\n", " ")
    lines = [marker, "", f"{sum(r['outcome'] == 'holds' for r in results)} of {len(results)} cases hold "
             f"({sum(r['outcome'] == 'FAILED' for r in results)} failed, "
             f"{sum(r['outcome'] == 'skipped' for r in results)} skipped). Generated by "
             "`python scripts/reliability_cases.py --out docs/reliability.md`.", "",
             "| group | case | outcome | what happened | s |", "|---|---|---|---|---|"]
    lines += [f"| {r['group']} | {cell(r['case'])} | {r['outcome']} | {cell(r['detail'])} | {r['seconds']} |"
              for r in results]
    path.write_text(head.rstrip() + "\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main_())
