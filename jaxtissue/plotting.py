"""Figures of jaxtissue's results (matplotlib, written to files)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

# --- trajectories ---


def plot_trajectory(columns: Mapping[str, np.ndarray], path: str | Path, title: str = "") -> Path:
    """Plot a trajectory table as written by ``jaxtissue dde`` and save it to ``path``.

    A lone cell (columns t, x) is one curve; a tissue (t, x_mean, x_std, x_min, x_max,
    theta_mean) shows the mean of x with its min-max band and mean +- std, and theta_mean on a
    second axis.
    """
    import matplotlib.pyplot as plt

    t = np.asarray(columns["t"])
    fig, ax = plt.subplots(figsize=(8, 3.5))
    if "x" in columns:
        ax.plot(t, columns["x"], lw=1, color="C0", label="x")
    else:
        mean, std = np.asarray(columns["x_mean"]), np.asarray(columns["x_std"])
        ax.fill_between(t, columns["x_min"], columns["x_max"], color="C0", alpha=0.15,
                        lw=0, label="x min-max")
        ax.fill_between(t, mean - std, mean + std, color="C0", alpha=0.3, lw=0,
                        label="x mean +- std")
        ax.plot(t, mean, lw=1, color="C0", label="x mean")
        other = ax.twinx()
        other.plot(t, columns["theta_mean"], lw=1, color="C1", label="theta mean")
        other.set_ylabel("theta (mean)", color="C1")
    ax.set_xlabel("t (dimensionless)")
    ax.set_ylabel("x (concentration)")
    ax.legend(loc="upper right", fontsize="small")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
