"""Atomic writes, checkpoint rotation and safe checkpoint loading.

Every file a run produces is written to a temporary file in the same folder and moved into
place with `os.replace`, so a crash leaves either the old file or the new one, never half of
one; the file then gets the usual mode (0666 less the umask, e.g. 0644), not mkstemp's 0600.
`save_rotating` keeps the previous checkpoint as `<name>.prev.pt`, and `load_latest` falls
back to it when the newest is unreadable, fails its checksum or holds non-finite numbers.
Checkpoints are loaded with `torch.load(..., weights_only=True)`: they hold only tensors and
plain Python containers, never pickled code. A full disk raises `DiskFull`, naming the file.

Checksums: `save_rotating` stores `checksum`, the SHA-256 of the payload's content
(`payload_checksum`: every key, value, tensor dtype, shape and byte, in order), inside the
payload; `load_checkpoint` recomputes it and refuses a file whose content changed after it was
written (a flipped or overwritten block that still unzips). Checkpoints written before
checksums existed have none and load as before.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import random
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from dreamsac.errors import DreamsacError


class CorruptCheckpoint(DreamsacError, RuntimeError):
    """A checkpoint file exists but cannot be read back (or holds non-finite numbers)."""


class DiskFull(OSError):
    """No space left for a file a run writes; what was there before is kept."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> None:
    """Write `path` atomically: `write(tmp)` fills a temporary file in the same folder (made
    with the parents), which then gets the usual mode and replaces `path`. On any error the
    temporary file is removed and `path` keeps its old content; a full disk raises `DiskFull`.
    The primitive behind the `atomic_*` writers below; figures and images use it directly."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as err:
        full = _is_disk_full(err) or (isinstance(err, Exception) and _free_bytes(path.parent) < 1 << 20)
        if os.path.exists(tmp):
            os.remove(tmp)
        if full:
            raise DiskFull(errno.ENOSPC, f"no space left on the device to write {path} (the previous "
                                         f"version, if any, is kept); free some space and resume") from err
        raise


def _is_disk_full(err: BaseException) -> bool:
    """ENOSPC, also when torch's zip writer reports it as 'enforce fail at inline_container.cc'."""
    while err is not None:
        if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        text = str(err)
        if "No space left" in text or ("inline_container" in text and "file write failed" in text):
            return True
        err = err.__cause__ or err.__context__
    return False


def _free_bytes(directory: Path) -> int:
    try:
        return shutil.disk_usage(directory).free
    except OSError:
        return 1 << 62


def remove_leftovers(directory: str | os.PathLike) -> list[Path]:
    """Delete the `.NAME.*.tmp` files an interrupted atomic write left in `directory` (and its
    replay folder). Only call this while holding the run's lock. Returns what was removed."""
    directory = Path(directory)
    removed = []
    for folder in (directory, directory / "replay"):
        if folder.is_dir():
            for f in folder.glob(".*.tmp"):
                f.unlink(missing_ok=True)
                removed.append(f)
    return removed


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def atomic_save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def atomic_torch_save(path: str | os.PathLike, obj: Any) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def previous_path(path: str | os.PathLike) -> Path:
    """checkpoint.pt -> checkpoint.prev.pt"""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


CHECKSUM = "checksum"  # the payload key of `payload_checksum`


def payload_checksum(state: Any) -> str:
    """SHA-256 of a checkpoint payload's content, without its own `checksum` key: dict keys in
    order, plain values by type and repr, tensors by dtype, shape and bytes. Lists and tuples
    hash alike (a weights-only load may return either)."""
    h = hashlib.sha256()

    def walk(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous().reshape(-1)
            h.update(f"T{t.dtype}{tuple(x.shape)}".encode())
            h.update(t.view(torch.uint8).numpy() if t.numel() else b"")
        elif isinstance(x, dict):
            items = [(k, v) for k, v in x.items() if not (x is state and k == CHECKSUM)]
            h.update(f"D{len(items)}".encode())
            for k, v in items:
                h.update(f"K{k!r}".encode())
                walk(v)
        elif isinstance(x, (list, tuple)):
            h.update(f"L{len(x)}".encode())
            for v in x:
                walk(v)
        else:
            h.update(f"V{type(x).__name__}:{x!r}".encode())

    walk(state)
    return h.hexdigest()


def save_rotating(path: str | os.PathLike, obj: Any) -> None:
    """Write `obj` to `path`, keeping the checkpoint it replaces as `previous_path(path)`.

    A dict payload gets its `checksum` (`payload_checksum`). The new file is complete
    (written and fsynced under a temporary name) before anything is renamed; a crash between
    the two renames leaves the previous checkpoint, which `load_latest` falls back to. The
    caller makes sure the file being rotated into prev was a good one: `rundir.open_run`
    moves a checkpoint that failed to load out of the way (`checkpoint.corrupt.pt`).
    """
    path = Path(path)
    if isinstance(obj, dict):
        obj = {**{k: v for k, v in obj.items() if k != CHECKSUM}, CHECKSUM: payload_checksum(obj)}
    staged = path.with_name(f".{path.name}.staged.tmp")
    atomic_torch_save(staged, obj)
    if path.exists():
        os.replace(path, previous_path(path))
    os.replace(staged, path)


@contextlib.contextmanager
def saving(path: str | os.PathLike):
    """Around a run's save of `path` (its checkpoint and the files that go with it): a full
    disk before the run's first checkpoint says so, instead of "resume", which would point at
    nothing."""
    path = Path(path)
    first = not path.exists() and not previous_path(path).exists()
    try:
        yield
    except DiskFull as err:
        if not first:
            raise
        raise DiskFull(errno.ENOSPC, f"no space left on the device to write the run's first checkpoint "
                                     f"{path}, so there is nothing to resume: free some space and start the "
                                     f"run again with --overwrite") from err


def nonfinite_tensors(state: Any, prefix: str = "") -> list[str]:
    """Names of the floating-point tensors in a (nested) state that hold NaN or inf."""
    bad = []
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() and not torch.isfinite(state).all():
            bad.append(prefix or "tensor")
    elif isinstance(state, dict):
        for k, v in state.items():
            bad += nonfinite_tensors(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            bad += nonfinite_tensors(v, f"{prefix}[{i}]")
    return bad


def nonfinite_message(state: dict) -> str | None:
    """Why a run state must not be saved (a tensor anywhere in it, weights, optimiser state or
    else, holds NaN / inf), or None."""
    bad = nonfinite_tensors(state)
    return f"{len(bad)} tensors are non-finite (e.g. {bad[0]})" if bad else None


def load_latest(path: str | os.PathLike, map_location: str | torch.device = "cpu", echo=print) -> tuple[dict, Path]:
    """The newest readable, finite checkpoint of `path` and `previous_path(path)`.

    Returns (state, file it came from). A file is unusable when it does not load, fails its
    checksum, or any tensor in it is non-finite. Says why when it falls back; raises
    `CorruptCheckpoint` naming both files when neither can be used.
    """
    path = Path(path)
    problems = []
    for candidate in (path, previous_path(path)):
        if not candidate.exists():
            problems.append(f"{candidate} does not exist")
            continue
        try:
            state = load_checkpoint(candidate, map_location)
        except CorruptCheckpoint as err:
            problems.append(str(err).split(";")[0])
            continue
        bad = nonfinite_tensors(state)
        if bad:
            problems.append(f"{candidate} holds non-finite numbers ({len(bad)} tensors, e.g. {bad[0]})")
            continue
        if candidate != path:
            echo(f"dreamsac: {problems[0]}; resuming from the previous checkpoint {candidate}")
        return state, candidate
    raise CorruptCheckpoint("no usable checkpoint: " + "; ".join(problems) +
                            "; delete the run directory to start over, or restore a backup")


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint safely (weights only) and verify its checksum (where it has one); a
    damaged file raises `CorruptCheckpoint`."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated zip, bad pickle, disallowed global, ...
        raise CorruptCheckpoint(
            f"checkpoint {path} is corrupt or not a DreamSAC checkpoint ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''}); delete it to start over, or "
            f"restore a backup"
        ) from err
    if isinstance(state, dict) and CHECKSUM in state and state[CHECKSUM] != payload_checksum(state):
        raise CorruptCheckpoint(f"checkpoint {path} fails its checksum (its content changed after it was "
                                f"written); delete it to start over, or restore a backup")
    return state


def rng_state() -> dict:
    """Python, NumPy (global) and torch RNG states as weights-only-loadable values."""
    state = {"python": random.getstate(), "torch": torch.get_rng_state()}
    np_state = np.random.get_state()
    state["numpy"] = (np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *np_state[2:])
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    random.setstate(_tuplify(state["python"]))
    torch.set_rng_state(state["torch"])
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), *rest))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _tuplify(x: Any) -> Any:
    return tuple(_tuplify(v) for v in x) if isinstance(x, (list, tuple)) else x
