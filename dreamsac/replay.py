"""Episode replay: sequences on disk, uniform (B, T) chunks from one stream in memory.

Each step is stored as DreamerV3 does: the observation x_t, the action a_{t-1} that led to it
(zeros at the first step), the reward r_t received on arriving, and flags is_first/is_terminal.
All stored episodes form one stream; a chunk of T steps starts uniformly anywhere in it and may
run on into the next episode, where `is_first` resets the model's state. Nothing is padded, so
no chunk can contain padding. Ongoing episodes are sampled as they grow.

On disk, `DIR/<id>.npz` is a finished episode; `DIR/<id>.partial.npz` an ongoing one, saved at
checkpoints so a resumed run keeps it (it is replaced when its episode finishes). When more
than `capacity` steps are held, whole oldest episodes leave memory (their files stay on disk).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np

from dreamsac.checkpoint import atomic_save_npz

Step = dict[str, np.ndarray]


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
            raise ValueError(f"replay holds {total} steps, fewer than one chunk of {length}")
        ends = np.cumsum(lengths)
        starts = self.rng.integers(0, total - length + 1, size=batch)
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

    # ------------------------------------------------------------------ resume
    def load(self) -> int:
        """Read the newest episodes from disk (finished and partial), up to capacity."""
        if not self.dir:
            return 0
        files = sorted(self.dir.glob("*.npz"), key=lambda p: p.stat().st_mtime)
        finished = {f.name.split(".")[0] for f in files if not f.name.endswith(".partial.npz")}
        kept, size = [], 0
        for f in reversed(files):
            ident = f.name.split(".")[0]
            if f.name.endswith(".partial.npz") and ident in finished:
                continue
            with np.load(f) as data:
                steps = {k: data[k] for k in data.files}
            kept.append({"id": ident, "steps": steps, "done": True})
            size += len(steps["is_first"])
            if size >= self.capacity:
                break
        self.episodes = kept[::-1]
        self.ongoing = {}
        return size


def _stack(steps: dict[str, list]) -> dict[str, np.ndarray]:
    return {k: np.stack(v) for k, v in steps.items()}


def _length(episode: dict) -> int:
    return len(episode["steps"]["is_first"])
