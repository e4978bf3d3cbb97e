"""A run directory's life: one writer at a time, no silent reuse, exact rollback on resume.

    RunLock(dir)        an OS lock (fcntl.flock on DIR/.lock) held for the whole run; a second
                        process gets `RunInUse` naming the PID that holds it. The kernel drops
                        the lock when its process dies, so a killed run never blocks the next.
    holds_run(dir)      the files that make DIR a run (a fresh `train` refuses such a DIR)
    clear_run(dir)      remove those files and folders, eval_*/ included (nothing else in DIR)
    rollback(dir, step) on resume: drop metrics.jsonl rows logged after the checkpoint's step
                        and the `.tmp` leftovers of interrupted writes
    open_run(dir, ...)  both sides of starting in DIR: resume (the newest usable checkpoint,
                        rolled back to) or fresh (refuse a reused DIR unless overwrite)
    starting()          during a run's start, SIGTERM / SIGINT raise `Interrupted`, so the
                        start is undone (`abandon_start`) instead of leaving half a run

Nothing is deleted before the new run can start. `--overwrite` moves the old run's files into
DIR/.overwritten/ (renames inside DIR, staged in .overwritten.new/ and committed by one rename:
nothing is copied, nothing is lost); the new run calls `started(dir)` after its first update
or checkpoint, which deletes them (as .overwritten.trash/). A start that fails, or is stopped
by a signal, calls `abandon_start(dir)`: the new run's files go and the old run's come back.
After a kill -9 anywhere in between, the next `open_run` (or `recover`) finishes the job.

No path escapes the run. The run's own files and folders (RUN_FILES, RUN_FOLDERS, eval_*/,
.lock) are refused when they are symbolic links (`check_own_paths`), the lock is opened with
O_NOFOLLOW, and a checkpoint that failed to load is moved to checkpoint.corrupt.pt on resume,
so the next rotation never makes it the fallback.

The replay's own rollback (episodes finished after the checkpoint) is `Replay.load`'s.
`NonFiniteError` lives in `dreamsac.errors` (the agent raises it too) and is re-exported here.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
from pathlib import Path

from dreamsac import checkpoint as ckpt
from dreamsac.errors import DreamsacError, Interrupted, NonFiniteError  # noqa: F401 (re-exported)

RUN_FILES = ("config.yaml", "checkpoint.pt", "checkpoint.prev.pt", "checkpoint.corrupt.pt", "metrics.jsonl",
             "adaptation.json", "job.json", "offline.json", "curve.jsonl")
RUN_FOLDERS = ("replay", "tb", "predictions", "eval", "curve")
LOCK = ".lock"
ASIDE = ".overwritten"  # the old run's files while an --overwrite starts
STAGED = ".overwritten.new"    # ... while they move into ASIDE or back out of it
TRASH = ".overwritten.trash"   # ... while they are deleted, once the new run has started


class RunError(DreamsacError, RuntimeError):
    """A run directory that cannot be used as asked; the message says what to do."""


class RunInUse(RunError):
    pass


class RunLock:
    """Exclusive lock on a run directory for the life of this object (or `with` block)."""

    def __init__(self, directory: str | os.PathLike):
        import fcntl

        self.path = Path(directory) / LOCK
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:  # never through a link: O_NOFOLLOW, and no truncation before the lock is ours
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as err:
            if os.path.islink(self.path):
                raise RunError(f"{self.path} is a symbolic link; a run's lock is never opened through a link: "
                               f"remove it (rm {self.path}) and start again") from None
            raise
        if os.fstat(fd).st_nlink > 1:  # a hard link: truncating it would change another file
            os.close(fd)
            raise RunError(f"{self.path} has other hard links; a run's lock must be its own file: remove it "
                           f"(rm {self.path}) and start again")
        self._fh = os.fdopen(fd, "r+")
        try:
            fcntl.flock(self._fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._fh.seek(0)
            holder = self._fh.read().strip() or "another process"
            self._fh.close()
            raise RunInUse(f"run directory {self.path.parent} is in use by {holder}; wait for it to "
                           f"finish (or stop it) before starting or resuming a run there") from None
        self._fh.seek(0)
        self._fh.truncate()
        self._fh.write(f"PID {os.getpid()}\n")
        self._fh.flush()

    def release(self) -> None:
        if self._fh and not self._fh.closed:
            self._fh.close()  # closing drops the flock

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _run_folders(d: Path) -> list[str]:
    """RUN_FOLDERS and the evaluations of the run stepped differently (`evaluate --set`:
    eval_<overrides>/)."""
    return [*RUN_FOLDERS, *sorted(f.name for f in d.glob("eval_*") if f.is_dir())]


def check_own_paths(directory: str | os.PathLike, names: tuple[str, ...] = ()) -> None:
    """Refuse (RunError, one line naming it) a run file or folder of DIR that is a symbolic
    link: the run never reads or writes through one (it could point anywhere). `names`:
    extra entries to check (e.g. an eval_<name>/ folder about to be written)."""
    d = Path(directory)
    for name in (*RUN_FILES, *RUN_FOLDERS, LOCK, ASIDE, STAGED, TRASH, *names, *(f.name for f in d.glob("eval_*"))):
        if os.path.islink(d / name):
            raise RunError(f"{d / name} is a symbolic link; a run's own files and folders are never used through "
                           f"links: replace it with a plain {'folder' if '.' not in name else 'file'} (or remove "
                           f"it), or choose another --logdir")


def holds_run(directory: str | os.PathLike) -> list[str]:
    """The run files and non-empty run folders in `directory` (empty list: a fresh directory)."""
    d = Path(directory)
    found = [f for f in RUN_FILES if (d / f).exists()]
    found += [f + "/" for f in _run_folders(d) if (d / f).is_dir() and any((d / f).iterdir())]
    return found


def _run_entries(d: Path) -> list[str]:
    """The run files and folders present in d (empty folders too)."""
    return [f for f in (*RUN_FILES, *_run_folders(d)) if os.path.lexists(d / f)]


def clear_run(directory: str | os.PathLike) -> None:
    """Remove a run's files and folders (what `holds_run` lists); other files, and an old run
    set aside by --overwrite (.overwritten/), stay."""
    d = Path(directory)
    for f in _run_entries(d):
        if (d / f).is_dir() and not (d / f).is_symlink():
            shutil.rmtree(d / f)
        else:
            (d / f).unlink()
    ckpt.remove_leftovers(d)


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM wait (blocked, then delivered) while the old run's files move, so no
    signal stops a move half-way."""
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _move_all(src: Path, dst: Path) -> None:
    for f in os.listdir(src):
        os.rename(src / f, dst / f)


def set_aside(directory: str | os.PathLike) -> None:
    """`--overwrite`: move the old run's files and folders into DIR/.overwritten/ (renames in
    DIR; nothing is deleted yet). `started` deletes them, `abandon_start` puts them back.

    The move is staged in DIR/.overwritten.new/ and committed by renaming that folder, so a
    crash half-way leaves a state `recover` undoes exactly; a rename that fails puts back what
    had moved and re-raises."""
    d = Path(directory)
    staged = d / STAGED
    with _signals_held():
        staged.mkdir()
        try:
            for f in _run_entries(d):
                os.rename(d / f, staged / f)
            os.rename(staged, d / ASIDE)
        except BaseException:
            _move_all(staged, d)
            staged.rmdir()
            raise


def started(directory: str | os.PathLike) -> None:
    """The new run has started for real (its first update or checkpoint): delete the old run
    set aside by --overwrite (renamed to .overwritten.trash/ first, so a kill during the
    deletion never leaves half an old run that looks whole)."""
    d = Path(directory)
    if (d / ASIDE).is_dir() and not (d / ASIDE).is_symlink():
        os.rename(d / ASIDE, d / TRASH)
    if (d / TRASH).is_dir() and not (d / TRASH).is_symlink():
        shutil.rmtree(d / TRASH)


def abandon_start(directory: str | os.PathLike) -> None:
    """A fresh start failed or was stopped: remove what it wrote and bring back the old run it
    was replacing (if --overwrite set one aside), as the directory was before the command.
    Each step leaves a state `recover` finishes: the new files go first, then the aside folder
    becomes .overwritten.new/ and its entries move back."""
    d = Path(directory)
    with _signals_held():
        clear_run(d)
        if (d / ASIDE).is_dir() and not (d / ASIDE).is_symlink():
            os.rename(d / ASIDE, d / STAGED)
        if (d / STAGED).is_dir() and not (d / STAGED).is_symlink():
            _move_all(d / STAGED, d)
            (d / STAGED).rmdir()


def set_aside_pending(directory: str | os.PathLike) -> bool:
    """An old run is set aside in DIR and waits for `started` or `abandon_start`."""
    d = Path(directory)
    return (d / ASIDE).is_dir() or (d / STAGED).is_dir()


def recover(directory: str | os.PathLike) -> None:
    """Finish an --overwrite that a kill -9 (or a failed rename) interrupted; call while
    holding the run's lock. .overwritten.trash/ (an old run being deleted) is deleted;
    .overwritten.new/ (a set-aside or a restore half done: nothing new was written since) moves
    back; .overwritten/ (the new run never got to its first update) means the new run's files
    go and the old run comes back."""
    d = Path(directory)
    for name in (ASIDE, STAGED, TRASH):
        if os.path.lexists(d / name) and not ((d / name).is_dir() and not (d / name).is_symlink()):
            raise RunError(f"{d / name} is not a folder dreamsac made (it keeps an old run there during "
                           f"--overwrite); move it out of {d} and start again")
    if (d / TRASH).exists():
        shutil.rmtree(d / TRASH)
    if (d / ASIDE).exists() or (d / STAGED).exists():
        with _signals_held():
            if (d / STAGED).exists():
                _move_all(d / STAGED, d)
                (d / STAGED).rmdir()
            if (d / ASIDE).exists():
                abandon_start(d)
        print(f"dreamsac: an --overwrite of {d} was interrupted before the new run started; the old run "
              f"is back in place")


@contextlib.contextmanager
def starting():
    """While a run starts (config, envs, model, data, source checkpoint), SIGTERM and SIGINT
    raise `Interrupted`, so the caller's clean-up (`abandon_start`) runs instead of the process
    dying with half a run in the directory. The old handlers come back afterwards."""
    def on_signal(signum, _frame):
        raise Interrupted(signum)

    try:
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    except ValueError:  # not the main thread: signals are not ours to handle
        yield
        return
    try:
        yield
    finally:
        with _signals_held():  # a signal now waits for the old handler instead of escaping the finally
            for s, handler in old.items():
                signal.signal(s, handler)


def rollback(directory: str | os.PathLike, step: int) -> dict:
    """Make DIR's logs agree with a checkpoint taken at agent step `step`: rows of
    metrics.jsonl after it are dropped (atomically; unreadable lines too), `.tmp` files of
    interrupted writes are removed. Returns what was done, for the resume message."""
    d = Path(directory)
    out = {"metrics_rows_dropped": 0, "tmp_removed": len(ckpt.remove_leftovers(d))}
    metrics = d / "metrics.jsonl"
    if metrics.exists():
        kept, dropped = [], 0
        for line in metrics.read_text().splitlines():
            try:
                row = json.loads(line)
                ok = isinstance(row, dict) and int(row.get("step", 0)) <= step
            except (ValueError, TypeError):
                ok = False
            if ok:
                kept.append(line)
            else:
                dropped += 1
        if dropped:
            ckpt.atomic_write_text(metrics, "".join(f"{line}\n" for line in kept))
        out["metrics_rows_dropped"] = dropped
    return out


def open_run(directory: str | os.PathLike, resume: bool, overwrite: bool) -> tuple[dict | None, Path | None]:
    """Start in a run directory (call while holding its `RunLock`). resume: load the newest
    usable checkpoint (`checkpoint.load_latest`), roll the logs back to its step and return
    (state, the file it came from); a newer checkpoint that failed to load is moved to
    checkpoint.corrupt.pt. Fresh: refuse a directory that holds a run unless `overwrite`
    (then set it aside: `set_aside`), remove leftovers and return (None, None). Either way, a
    run file that is a symbolic link is refused first."""
    d = Path(directory)
    check_own_paths(d)
    recover(d)
    if resume:
        state, source = ckpt.load_latest(d / "checkpoint.pt")
        newest = d / "checkpoint.pt"
        if source != newest and newest.exists():  # never rotate a bad file into the fallback
            os.replace(newest, d / "checkpoint.corrupt.pt")
            print(f"dreamsac: moved the unusable {newest} to {d / 'checkpoint.corrupt.pt'}")
        step = state["counters"]["step"]
        undone = rollback(d, step)
        if undone["metrics_rows_dropped"] or undone["tmp_removed"]:
            print(f"resume: back to step {step}: dropped {undone['metrics_rows_dropped']} metrics rows logged "
                  f"after the checkpoint, removed {undone['tmp_removed']} leftover .tmp files")
        return state, source
    existing = holds_run(d)
    if existing and not overwrite:
        raise RunError(f"{d} already holds a run ({', '.join(existing)}); pass --resume to continue it, "
                       f"--overwrite to replace it, or choose another --logdir")
    if existing:
        set_aside(d)
    ckpt.remove_leftovers(d)
    return None, None
