"""Metrics to `RUN/metrics.jsonl` (one JSON object per log step) and to TensorBoard."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from dreamsac.checkpoint import atomic_write_text


class Logger:
    def __init__(self, logdir: str | os.PathLike, tensorboard: bool = True, purge_step: int | None = None):
        """purge_step (a resumed run: checkpoint step + 1): TensorBoard hides the events of the
        previous process at and after that step, so curves do not double back."""
        self.dir = Path(logdir)
        self.jsonl = open(self.dir / "metrics.jsonl", "a", buffering=1)
        self.tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter  # lazy: +1.1 s at import

            self.tb = SummaryWriter(str(self.dir / "tb"), purge_step=purge_step)
        self._sums: dict[str, list] = defaultdict(list)

    def add(self, metrics: dict[str, float]) -> None:
        """Accumulate values; `write` logs their means."""
        for k, v in metrics.items():
            self._sums[k].append(float(v))

    def write(self, step: int, extra: dict[str, float] | None = None) -> dict[str, float]:
        row = {k: float(np.mean(v)) for k, v in self._sums.items()}
        row.update(extra or {})
        self._sums.clear()
        self.jsonl.write(json.dumps({"step": step, **row}) + "\n")
        if self.tb:
            for k, v in row.items():
                self.tb.add_scalar(k, v, step)
            self.tb.flush()
        return row

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        if self.tb:
            self.tb.add_image(tag, image, step, dataformats="HWC")

    def close(self) -> None:
        self.jsonl.close()
        if self.tb:
            self.tb.close()


def print_json(obj, out: str | os.PathLike | None = None) -> str:
    """Print `obj` as indented JSON and, with `out`, write it there too (atomically, parents
    created): the tail of every benchmark and results script."""
    text = json.dumps(obj, indent=2)
    print(text)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, text + "\n")
    return text
