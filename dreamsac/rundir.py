"""A run directory's life: one writer at a time, no silent reuse, exact rollback on resume.

    RunLock(dir)        an OS lock (fcntl.flock on DIR/.lock) held for the whole run; a second
                        process gets `RunInUse` naming the PID that holds it. The kernel drops
                        the lock when its process dies, so a killed run never blocks the next.
    holds_run(dir)      the files that make DIR a run (a fresh `train` refuses such a DIR)
    clear_run(dir)      `--overwrite`: remove those files and folders, eval_*/ included (nothing else in DIR)
    rollback(dir, step) on resume: drop metrics.jsonl rows logged after the checkpoint's step
                        and the `.tmp` leftovers of interrupted writes
    open_run(dir, ...)  both sides of starting in DIR: resume (the newest usable checkpoint,
                        rolled back to) or fresh (refuse a reused DIR unless overwrite)

The replay's own rollback (episodes finished after the checkpoint) is `Replay.load`'s.
`NonFiniteError` lives in `dreamsac.errors` (the agent raises it too) and is re-exported here.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from dreamsac import checkpoint as ckpt
from dreamsac.errors import DreamsacError, NonFiniteError  # noqa: F401 (NonFiniteError: re-exported)

RUN_FILES = ("config.yaml", "checkpoint.pt", "checkpoint.prev.pt", "metrics.jsonl", "adaptation.json",
             "job.json", "offline.json")
RUN_FOLDERS = ("replay", "tb", "predictions", "eval")


class RunError(DreamsacError, RuntimeError):
    """A run directory that cannot be used as asked; the message says what to do."""


class RunInUse(RunError):
    pass


class RunLock:
    """Exclusive lock on a run directory for the life of this object (or `with` block)."""

    def __init__(self, directory: str | os.PathLike):
        import fcntl

        self.path = Path(directory) / ".lock"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "a+")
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


def holds_run(directory: str | os.PathLike) -> list[str]:
    """The run files and non-empty run folders in `directory` (empty list: a fresh directory)."""
    d = Path(directory)
    found = [f for f in RUN_FILES if (d / f).exists()]
    found += [f + "/" for f in _run_folders(d) if (d / f).is_dir() and any((d / f).iterdir())]
    return found


def clear_run(directory: str | os.PathLike) -> None:
    """Remove a run's files and folders (what `holds_run` lists); other files stay."""
    d = Path(directory)
    for f in RUN_FILES:
        (d / f).unlink(missing_ok=True)
    for f in _run_folders(d):
        if (d / f).is_dir():
            shutil.rmtree(d / f)
    ckpt.remove_leftovers(d)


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
    (state, the file it came from). Fresh: refuse a directory that holds a run unless
    `overwrite` (then clear it), remove leftovers and return (None, None)."""
    d = Path(directory)
    if resume:
        state, source = ckpt.load_latest(d / "checkpoint.pt")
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
        clear_run(d)
    ckpt.remove_leftovers(d)
    return None, None
