"""PNG figures of the evaluation and the report (matplotlib, Agg backend; atomic writes)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from dreamsac.checkpoint import atomic_write
from dreamsac.visualize import prediction_strip, save_png


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(buf.getvalue()))


def prediction_strip_png(path: Path, truth: np.ndarray, pred: np.ndarray) -> None:
    """truth (B, T, h, w, 3) uint8, pred in [0, 1]; frame 0 is the observed one."""
    save_png(path, prediction_strip(truth, pred, context=1, every=max(1, truth.shape[1] // 9)))


def curve_png(path: Path, curves: dict[str, np.ndarray], xlabel: str, ylabel: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3))
    for label, y in curves.items():
        ax.plot(np.arange(1, len(y) + 1) if "MSE" in label else np.arange(len(y)), y, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, path)


def views_png(path: Path, images: np.ndarray) -> None:
    """images (M, V, h, w, 3): one row per state, one column per view."""
    rows = [np.concatenate(list(row), 1) for row in images]
    save_png(path, np.concatenate(rows, 0))


def tsne_png(path: Path, emb: np.ndarray, views) -> None:
    """emb (M, V, 2): colour = physical state, marker = view."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.5, 4))
    markers = "os^Dv<>px*"
    cmap = plt.get_cmap("tab10")
    for v, az in enumerate(views):
        ax.scatter(emb[:, v, 0], emb[:, v, 1], c=[cmap(m % 10) for m in range(emb.shape[0])],
                   marker=markers[v % len(markers)], s=30, label=f"azimuth {az:g}")
    ax.set_title("t-SNE of latents: colour = state, marker = view", fontsize=8)
    ax.legend(fontsize=6)
    _save(fig, path)


def scatter_png(path: Path, x: np.ndarray, y: np.ndarray, xlabel: str, ylabel: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 3.5))
    ax.scatter(x, y, s=4, alpha=0.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    _save(fig, path)


def bands_png(path: Path, series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], title: str,
              xlabel: str = "agent steps", ylabel: str = "return") -> None:
    """series: label -> (x, mean, std); the band is mean +- std over seeds."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for label, (x, mean, std) in series.items():
        ax.plot(x, mean, label=label)
        ax.fill_between(x, mean - std, mean + std, alpha=0.2)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, path)
