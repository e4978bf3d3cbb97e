"""Episode replay: sequences on disk, uniform (B, T) chunks from one stream in memory.

Each step is stored as DreamerV3 does: the observation x_t, the action a_{t-1} that led to it
(zeros at the first step), the reward r_t received on arriving, and flags is_first/is_terminal.
All stored episodes form one stream; a chunk of T steps starts uniformly anywhere in it and may
run on into the next episode, where `is_first` resets the model's state. Nothing is padded, so
no chunk can contain padding. Ongoing episodes are sampled as they grow.

On disk, `DIR/<id>.npz` is a finished episode; `DIR/<id>.partial.npz` an ongoing one, saved at
checkpoints so a resumed run keeps it (it is replaced when its episode finishes). When more
than `capacity` steps are held, whole oldest episodes leave memory (their files stay on disk).

Exact resume: a checkpoint stores `listing()`, the (id, length) of every episode in memory.
`load(listing, since)` reads exactly those, cut to their recorded lengths, so the replay holds
what the checkpoint counts; episode files written after the checkpoint (`since`) are moved to
`DIR/dropped/`. An ongoing episode resumes as a finished, truncated one: the environments
start new episodes after a resume (simulator state is not checkpointed). Every file read is
checked (keys, numeric arrays of one length, uint8 images of the expected shape, actions of
the run's size, finite rewards and actions); a bad one raises `ReplayError` naming it. An
episode id read from a listing must be a plain file name (`EPISODE_ID`): a checkpoint that
names `../../x` is refused, never read from or written beside.

`windows` cuts open-loop prediction windows out of whole episodes (`dreamsac evaluate` and the
learning curves of `dreamsac fit`).
"""

from __future__ import annotations

import os
import re
import shutil
import uuid
import zipfile
from pathlib import Path

import numpy as np

from dreamsac.checkpoint import atomic_save_npz
from dreamsac.errors import ConfigError, DreamsacError

Step = dict[str, np.ndarray]
KEYS = ("image", "action", "reward", "is_first", "is_terminal")
EPISODE_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")  # what an episode's file name is made of (uuid hex here)


class ReplayError(DreamsacError, ValueError):
    """A replay file that is not a readable DreamSAC episode; the message names it."""


def read_episode(path: Path, image_shape: tuple | None = None, action_dim: int | None = None) -> dict[str, np.ndarray]:
    """One episode file -> {key: (L, ...) array}, checked (with `action_dim`: actions of that
    size). No pickles are ever loaded."""
    what = f"replay file {path} is not a DreamSAC episode"
    hint = f"; move it out of {path.parent} (or delete it) and resume"
    try:
        with np.load(path, allow_pickle=False) as data:
            steps = {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as err:
        reason = "not an .npz archive" if "pickle" in str(err) else f"{type(err).__name__}: {err}"
        raise ReplayError(f"{what} ({reason}){hint}") from None
    missing = [k for k in KEYS if k not in steps]
    if missing:
        raise ReplayError(f"{what} (missing {', '.join(missing)}){hint}")
    odd = [k for k, v in steps.items() if v.dtype.kind not in "biuf"]
    if odd:
        raise ReplayError(f"{what} ({', '.join(f'{k} is {steps[k].dtype}' for k in odd)}; every array must be "
                          f"numeric or boolean){hint}")
    lengths = {len(v) if v.ndim else -1 for v in steps.values()}
    if len(lengths) != 1 or -1 in lengths:
        raise ReplayError(f"{what} (its arrays have different lengths){hint}")
    image = steps["image"]
    if image.dtype != np.uint8 or image.ndim != 4 or image.shape[-1] != 3:
        raise ReplayError(f"{what} (images must be uint8 (L, H, W, 3), got {image.dtype} {image.shape}){hint}")
    if image_shape is not None and tuple(image.shape[1:]) != tuple(image_shape):
        raise ReplayError(f"replay file {path} holds {image.shape[1]}x{image.shape[2]} images, this run uses "
                          f"{image_shape[0]}x{image_shape[1]}{hint}")
    action = steps["action"]
    if action.ndim != 2 or (action_dim is not None and action.shape[1] != action_dim):
        want = f"(L, {action_dim})" if action_dim is not None else "(L, A)"
        raise ReplayError(f"replay file {path} holds actions of shape {action.shape}, this run's are {want}{hint}")
    if not np.isfinite(steps["reward"]).all() or not np.isfinite(steps["action"]).all():
        raise ReplayError(f"replay file {path} holds non-finite rewards or actions{hint}")
    return steps


class Replay:
    def __init__(self, directory: str | os.PathLike | None, capacity: int, seed: int = 0):
        self.dir = Path(directory) if directory else None
        if self.dir:
            self.dir.mkdir(parents=True, exist_ok=True)
        self.capacity = capacity
        self.rng = np.random.default_rng(seed)
        self.episodes: list[dict] = []        # {"id": str, "steps": {key: [array]} | arrays, "done": bool}
        self.ongoing: dict[int, dict] = {}    # worker index -> its episode being recorded
        self.total_added = 0                  # steps ever added (a counter for logs and resume)
        self.last_sampled: list[str] = []     # episode ids of the last batch (named on errors)

    # ------------------------------------------------------------------ writing
    def add(self, step: Step, worker: int = 0) -> None:
        """Append one step of `worker`'s stream; `step["is_first"]` starts a new episode."""
        if step["is_first"] or worker not in self.ongoing:
            if worker in self.ongoing:
                self._finish(worker)
            episode = {"id": uuid.uuid4().hex[:12], "steps": {k: [] for k in step}, "done": False}
            self.ongoing[worker] = episode
            self.episodes.append(episode)
        for k, v in step.items():
            self.ongoing[worker]["steps"][k].append(np.asarray(v))
        self.total_added += 1
        if step.get("is_last", False) or step["is_terminal"]:
            self._finish(worker)
        self._evict()

    def _finish(self, worker: int) -> None:
        episode = self.ongoing.pop(worker)
        episode["steps"] = _stack(episode["steps"])
        episode["done"] = True
        if self.dir:
            atomic_save_npz(self.dir / f"{episode['id']}.npz", episode["steps"])
            partial = self.dir / f"{episode['id']}.partial.npz"
            if partial.exists():
                partial.unlink()

    def save_ongoing(self) -> None:
        """Write every ongoing episode as `<id>.partial.npz` (called at checkpoints)."""
        if not self.dir:
            return
        for episode in self.ongoing.values():
            if len(episode["steps"]["is_first"]):
                atomic_save_npz(self.dir / f"{episode['id']}.partial.npz", _stack(episode["steps"]))

    def _evict(self) -> None:
        while len(self) > self.capacity and len(self.episodes) > 1 and self.episodes[0]["done"]:
            self.episodes.pop(0)

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return sum(_length(e) for e in self.episodes)

    def sample(self, batch: int, length: int) -> dict[str, np.ndarray]:
        """Uniform chunks of the stream: dict of (batch, length, ...) arrays."""
        lengths = np.array([_length(e) for e in self.episodes])
        total = int(lengths.sum())
        if total < length:
            raise ReplayError(f"replay holds {total} steps, fewer than one chunk of {length}")
        ends = np.cumsum(lengths)
        starts = self.rng.integers(0, total - length + 1, size=batch)
        firsts = np.searchsorted(ends, starts, side="right")
        self.last_sampled = sorted({self.episodes[int(i)]["id"] for i in firsts})
        chunks = [self._chunk(int(s), length, ends) for s in starts]
        return {k: np.stack([c[k] for c in chunks]) for k in chunks[0]}

    def _chunk(self, start: int, length: int, ends: np.ndarray) -> Step:
        index = int(np.searchsorted(ends, start, side="right"))
        offset = start - (ends[index - 1] if index else 0)
        parts: dict[str, list] = {}
        need = length
        while need > 0:
            steps = self.episodes[index]["steps"]
            take = min(need, _length(self.episodes[index]) - offset)
            for k, v in steps.items():
                parts.setdefault(k, []).append(np.asarray(v[offset:offset + take]))
            need -= take
            index, offset = index + 1, 0
        chunk = {k: np.concatenate(v) for k, v in parts.items()}
        chunk["is_first"] = chunk["is_first"].copy()
        chunk["is_first"][0] = True  # the model starts from its initial state in every chunk
        return chunk

    def files(self, ids: list[str]) -> list[str]:
        """The files on disk of episode ids (finished or partial), for messages."""
        out = []
        for i in ids:
            for name in (f"{i}.npz", f"{i}.partial.npz"):
                if self.dir and (self.dir / name).exists():
                    out.append(str(self.dir / name))
                    break
        return out

    @classmethod
    def from_folder(cls, directory: str | os.PathLike, capacity: int, seed: int = 0,
                    image_shape: tuple | None = None, action_dim: int | None = None) -> "Replay":
        """An in-memory replay of the episodes in a folder (a fixed dataset): the folder is
        read once, checked file by file (one action size, `action_dim` or the first file's),
        and never written."""
        replay = cls(None, capacity, seed)
        replay._load_newest(Path(directory), image_shape, action_dim)
        return replay

    # ------------------------------------------------------------------ resume
    def listing(self) -> list[list]:
        """[id, length] of every episode in memory, oldest first (stored in checkpoints)."""
        return [[e["id"], _length(e)] for e in self.episodes]

    def load(self, listing: list | None = None, since: float | None = None,
             image_shape: tuple | None = None, action_dim: int | None = None) -> int:
        """Read episodes from disk; returns the steps held.

        With `listing` (a checkpoint's): exactly those episodes, each cut to its recorded
        length, and files not listed that were written after `since` go to DIR/dropped/.
        Without (older checkpoints): the newest files, finished and partial, up to capacity.
        """
        if not self.dir:
            return 0
        if listing is None:
            return self._load_newest(self.dir, image_shape, action_dim)
        listing = _checked_listing(listing, self.dir)
        kept = []
        for ident, length in listing:
            path = next((p for p in (self.dir / f"{ident}.npz", self.dir / f"{ident}.partial.npz") if p.exists()), None)
            if path is None:
                raise ReplayError(f"replay episode {ident} that the checkpoint counts is missing from {self.dir} "
                                  f"(neither {ident}.npz nor {ident}.partial.npz); restore it, or start a new run")
            steps = read_episode(path, image_shape, action_dim)
            full = len(steps["is_first"])
            if full < length:
                raise ReplayError(f"replay file {path} holds {full} steps, the checkpoint "
                                  f"counts {length}; restore it, or start a new run")
            steps = {k: v[:length] for k, v in steps.items()}
            if full > length:  # it went on after the checkpoint: keep the counted part on disk
                atomic_save_npz(self.dir / f"{ident}.partial.npz", steps)
                if path.name == f"{ident}.npz":
                    self._drop(path)
            kept.append({"id": ident, "steps": steps, "done": True})
        listed = {ident for ident, _ in listing}
        if since is not None:
            for f in self.dir.glob("*.npz"):
                if f.name.split(".")[0] not in listed and f.stat().st_mtime > since:
                    self._drop(f)
        for f in self.dir.glob("*.partial.npz"):  # listed partials whose episode finished later
            if f.name.split(".")[0] in listed and (self.dir / (f.name.split(".")[0] + ".npz")).exists():
                f.unlink()
        self.episodes, self.ongoing = kept, {}
        return len(self)

    def _drop(self, path: Path) -> None:
        """Move a file the checkpoint does not count to DIR/dropped/ (kept for inspection)."""
        if (self.dir / "dropped").is_symlink():
            raise ReplayError(f"{self.dir / 'dropped'} is a symbolic link; a run's files are never moved through "
                              f"links: replace it with a plain folder (or remove it) and resume")
        (self.dir / "dropped").mkdir(exist_ok=True)
        shutil.move(str(path), str(self.dir / "dropped" / path.name))

    def _load_newest(self, directory: Path, image_shape: tuple | None, action_dim: int | None = None) -> int:
        files = sorted(directory.glob("*.npz"), key=lambda p: p.stat().st_mtime)
        finished = {f.name.split(".")[0] for f in files if not f.name.endswith(".partial.npz")}
        kept, size = [], 0
        for f in reversed(files):
            ident = f.name.split(".")[0]
            if f.name.endswith(".partial.npz") and ident in finished:
                continue
            steps = read_episode(f, image_shape, action_dim)
            action_dim = steps["action"].shape[1]  # one action size for the whole folder
            kept.append({"id": ident, "steps": steps, "done": True})
            size += len(steps["is_first"])
            if size >= self.capacity:
                break
        self.episodes = kept[::-1]
        self.ongoing = {}
        return size


def _checked_listing(listing, directory: Path) -> list[tuple[str, int]]:
    """A checkpoint's replay listing as (id, length) pairs, each id a plain file name
    (`EPISODE_ID`) and each length a count; anything else is refused before a file is touched."""
    out = []
    for entry in listing:
        ok = isinstance(entry, (list, tuple)) and len(entry) == 2
        ident, length = entry if ok else (entry, None)
        if not (isinstance(ident, str) and EPISODE_ID.fullmatch(ident)):
            raise ReplayError(f"the checkpoint's replay listing names episode {str(ident)[:80]!r}, which is not a plain "
                              f"file name; it was not written by dreamsac: restore the run from a backup, or start a "
                              f"new run (nothing outside {directory} is read)")
        if not (isinstance(length, int) and not isinstance(length, bool) and length >= 0):
            raise ReplayError(f"the checkpoint's replay listing gives episode {ident} the length {length!r}; restore "
                              f"the run from a backup, or start a new run")
        out.append((ident, length))
    return out


def _stack(steps: dict[str, list]) -> dict[str, np.ndarray]:
    return {k: np.stack(v) for k, v in steps.items()}


def _length(episode: dict) -> int:
    return len(episode["steps"]["is_first"])


def windows(episodes: list[dict], horizon: int, count: int, rng: np.random.Generator, context: int = 1) -> dict:
    """`count` prediction windows of 1 + horizon frames drawn without replacement from whole
    episodes ({key: (L+1, ...)}, action (L, A), as `evaluation.evaluate.collect` returns them):
    obs0 {key: (K, ...)}, actions (K, H, A), truth (K, H, ...) images; with context C > 1 also
    `context`: the C observations ending at obs0 and the action leading into each (zeros
    for the first);
    with a `state` key (the probes) `states` (K, H, d), the true state of each predicted frame.
    Too short episodes raise `ConfigError`."""
    valid = [(e, t) for e, ep in enumerate(episodes) for t in range(context - 1, len(ep["action"]) - horizon + 1)]
    if not valid:
        raise ConfigError(f"no episode is longer than the horizon {horizon}; raise --max-steps")
    pick = [valid[i] for i in rng.choice(len(valid), size=min(count, len(valid)), replace=False)]
    keys = [k for k in episodes[0] if k not in ("action", "energy", "state")]
    obs0 = {k: np.stack([episodes[e][k][t] for e, t in pick]) for k in keys}
    actions = np.stack([episodes[e]["action"][t:t + horizon] for e, t in pick])
    truth = np.stack([episodes[e]["image"][t + 1:t + 1 + horizon] for e, t in pick])
    out = {"obs0": obs0, "actions": actions, "truth": truth}
    if context > 1:
        out["context"] = {"obs": {k: np.stack([episodes[e][k][t - context + 1:t + 1] for e, t in pick]) for k in keys},
                          "prev_actions": np.stack([np.concatenate([np.zeros((1, actions.shape[-1]), np.float32),
                                                                    episodes[e]["action"][t - context + 1:t]])
                                                    for e, t in pick])}
    if "state" in episodes[0]:  # probes: the true (q, p) of the predicted frames
        out["states"] = np.stack([episodes[e]["state"][t + 1:t + 1 + horizon] for e, t in pick])
    return out
