"""Image strips of open-loop predictions: for each sample, rows truth / prediction / |error|."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from dreamsac.checkpoint import atomic_write


def prediction_strip(truth: np.ndarray, pred: np.ndarray, context: int, every: int = 0) -> np.ndarray:
    """truth (B, T, H, W, 3) uint8, pred (B, T, H, W, 3) in [0, 1] -> (3*B*H, k*W, 3) uint8.

    Shows every `every`-th frame (default: about 10 columns); a red bar marks the first
    open-loop frame after the `context` observed ones.
    """
    B, T, H, W, _ = truth.shape
    every = every or max(1, T // 10)
    idx = np.arange(0, T, every)
    truth = truth.astype(np.float32) / 255.0
    rows = []
    for b in range(B):
        err = np.abs(truth[b] - pred[b])
        for seq in (truth[b], pred[b], err):
            frames = seq[idx].copy()                          # (k, H, W, 3)
            for j, t in enumerate(idx):
                if t >= context:
                    frames[j, :2] = (1.0, 0.0, 0.0)          # open-loop marker
            rows.append(np.concatenate(list(frames), 1))      # (H, k*W, 3)
    return (np.clip(np.concatenate(rows, 0), 0, 1) * 255).astype(np.uint8)


def save_png(path: str | os.PathLike, image: np.ndarray) -> None:
    path = Path(path)
    atomic_write(path, lambda tmp: Image.fromarray(image).save(tmp, format="PNG"))
