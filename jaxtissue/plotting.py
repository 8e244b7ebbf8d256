"""Figures: matplotlib functions that take computed results and write an image file.

Each function draws one figure from arrays (no computation beyond what the picture needs) and
returns the path it wrote. The command line selects the non-interactive Agg backend.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from jaxtyping import ArrayLike, Float

# matplotlib.pyplot is imported by the functions that draw: the package imports this module,
# and at the top pyplot would add ~1 s to `import jaxtissue` and to every command line.

from .errors import ParameterError


def plot_tissue_stability(B_T: np.ndarray, max_real: np.ndarray, uniform: np.ndarray,
                          lone: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Growth rate of the uniform tissue state against B_T (docs/model.md section 8).

    Args:
        B_T: (n,) conversion rates (log axis).
        max_real: (n,) largest real part of the rightmost roots over all spatial modes.
        uniform: (n,) complex rightmost root of the uniform mode.
        lone: (n,) complex rightmost root of the lone cell (no T) at the same A, B, tau.
        path: the image file to write.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    ax.plot(B_T, max_real, "o-", lw=2, label="tissue: max Re over spatial modes")
    ax.plot(B_T, np.real(uniform), "s--", ms=4, label="tissue: uniform mode")
    ax.plot(B_T, np.real(lone), "k:", lw=2, label="lone cell, no T")
    ax.axhline(0.0, color="grey", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel(r"$B_T$")
    ax.set_ylabel(r"Re $\lambda$ of the rightmost root")
    return _finish(fig, ax, path, title)


# The paper's two marked points of Fig. 2a in the (tau*A, tau*B) plane (docs/model.md section
# 4), with what each shows: inside the U the lone cell oscillates, outside it is steady.
PAPER_POINTS = ((3000.0, 30.0), (120.0, 30.0))
PAPER_POINT_LABELS = ("oscillatory", "stable")


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Lay out, write (format from the suffix, parent folders created) and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _finish(fig, ax, path, title: str | None, legend_loc: str = "best") -> Path:
    """The common end of a line plot: optional title, legend, log-friendly grid, saved."""
    if title:
        ax.set_title(title)
    ax.legend(loc=legend_loc, fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return save_figure(fig, path)


def plot_hopf_curve(curves: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | Path,
                    points: Sequence[tuple[float, float]] = PAPER_POINTS,
                    title: str = "", point_labels: Sequence[str] = PAPER_POINT_LABELS) -> Path:
    """The neutral curve(s) of the lone cell in the (tau*A, tau*B) plane (paper Fig. 2a).

    Args:
        curves: label (e.g. the prefactor option) -> (tau_A, tau_B) arrays of one curve.
        path: the image file to write (format from its suffix).
        points: (tau*A, tau*B) points drawn as black squares (default: the paper's two).
        title: optional title.
        point_labels: what each point shows, written beside it (default: the paper's
            oscillatory and stable points).
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    for label, (tau_a, tau_b) in curves.items():
        ax.plot(tau_a, tau_b, lw=2, label=f"prefactor = {label}")
    for (ta, tb), what in zip(points, point_labels, strict=True):
        ax.plot([ta], [tb], "ks", ms=7)
        ax.annotate(f"{what} ({ta:g}, {tb:g})", (ta, tb), textcoords="offset points",
                    xytext=(6, -12), fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel(r"$\tau A$")
    ax.set_ylabel(r"$\tau B$")
    ax.text(0.97, 0.95, "inside the U: oscillatory\noutside: stable steady state",
            transform=ax.transAxes, ha="right", va="top", fontsize=8)
    return _finish(fig, ax, path, title, legend_loc="lower right")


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
    return save_figure(fig, path)


def plot_order_parameters(t: np.ndarray, R1: np.ndarray, R2: np.ndarray, path: str | Path,
                          title: str = "", null: tuple[float, float] | None = None,
                          window: tuple[float, float] | None = None, note: str = "",
                          control: tuple[np.ndarray, np.ndarray, str] | None = None) -> Path:
    """The Kuramoto order parameters of the cell phases against time: R1 (synchrony) and R2
    (high with R1 low: two anti-phase clusters).

    Args:
        null: (mean, sd) of R1 for independent phases, drawn as a line with a 3 sd band.
        window: (start, end) of the stationary window the phases come from, shaded.
        note: text drawn on the axes (e.g. why the order parameters are not defined).
        control: (t, R1, label) of a control run, drawn beside R1.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    if window is not None:
        ax.axvspan(*window, color="0.92", zorder=0, label="stationary window")
    if null is not None and np.isfinite(null[0]):
        ax.axhline(null[0], color="0.4", lw=1.0, ls="--",
                   label=f"independent phases: {null[0]:.3f}")
        ax.axhspan(max(0.0, null[0] - 3 * null[1]), null[0] + 3 * null[1], color="0.6",
                   alpha=0.25, lw=0)
    ax.plot(t, R1, lw=1.5, label=r"$R_1 = |\langle e^{i\varphi}\rangle|$")
    ax.plot(t, R2, lw=1.5, label=r"$R_2 = |\langle e^{2i\varphi}\rangle|$")
    if control is not None:
        ax.plot(control[0], control[1], lw=1.5, color="k", ls=":", label=f"$R_1$, {control[2]}")
    ax.set_xlim(float(np.min(t)), float(np.max(t)))
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("t (time units)")
    ax.set_ylabel("order parameter")
    if note:
        _note(ax, note)
    return _finish(fig, ax, path, title)


def _note(ax, text: str) -> None:
    """A wrapped text box in the middle of the axes."""
    ax.text(0.5, 0.5, "\n".join(textwrap.wrap(text, 70)), transform=ax.transAxes,
            ha="center", va="center", fontsize=8,
            bbox=dict(boxstyle="round", facecolor="white", alpha=0.9))


# --- spectra ---


def plot_spectrum(omega: np.ndarray, power: np.ndarray, power_lna: np.ndarray, path: str | Path,
                  peaks: Float[ArrayLike, " P"] | Sequence[float] = (),
                  marks: Mapping[str, float] | None = None,
                  title: str = "", power_slow: np.ndarray | None = None) -> Path:
    """Log power against angular frequency, with the linear-noise curve and marked frequencies.

    Args:
        omega, power, power_lna: (F,) frequencies and the two spectra.
        power_slow: optional (F,) spectrum of the slow variable (total protein / g^2), the one
            the linear-noise curve describes (the monomer also carries fast dimer noise).
        path: the image file to write.
        peaks: detected peak frequencies (drawn as dots on the spectrum).
        marks: label -> frequency, drawn as vertical lines (e.g. {"pi/tau": 0.524}).
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    keep = omega > 0
    ax.semilogy(omega[keep], power[keep], lw=1.5, label="SSA (Welch, ensemble mean)")
    if power_slow is not None:
        ax.semilogy(omega[keep], np.asarray(power_slow)[keep], lw=1.2, color="C1",
                    label="SSA, slow variable (total protein / $g^2$)")
    ax.semilogy(omega[keep], power_lna[keep], "k--", lw=1.2, label="linear noise")
    if len(peaks):
        ax.semilogy(peaks, np.interp(peaks, omega, power), "ro", ms=4, label="peaks")
    for i, (label, w) in enumerate((marks or {}).items()):
        ax.axvline(w, color=f"C{i + 2}", ls=":", lw=1.2, label=f"{label} = {w:.3f}")
    ax.set_xlabel(r"angular frequency $\omega$")
    ax.set_ylabel(r"power of $x = X/\Omega$")
    return _finish(fig, ax, path, title)


# --- patterns ---


def plot_phase_distribution(path: str | Path, times: Float[ArrayLike, " _T"],
                            edges: Float[ArrayLike, " _E"], density: Float[ArrayLike, "_T _B"],
                            title: str = "", note: str = "") -> Path:
    """Density of the cell phases against time as an image (paper Fig. 5).

    Args:
        path: the image file to write.
        times: (T,) frame times.
        edges: (B + 1,) phase bin edges (radians), as from
            :func:`jaxtissue.patterns.phase_distribution`.
        density: (T, B) phase density of every frame (per radian).
        title: optional title.
        note: text drawn on the axes (e.g. why the phases are not defined).
    """
    import matplotlib.pyplot as plt

    times, edges, density = (np.asarray(a, dtype=float) for a in (times, edges, density))
    if times.ndim != 1 or edges.ndim != 1 or density.shape != (times.size, edges.size - 1):
        raise ParameterError(f"density must have shape (len(times), len(edges) - 1) = "
                             f"({times.size}, {edges.size - 1}), got {density.shape}")
    fig, ax = plt.subplots(figsize=(7.0, 3.5))
    centres = 0.5 * (edges[1:] + edges[:-1])
    image = ax.pcolormesh(times, centres, density.T, shading="nearest", cmap="viridis")
    fig.colorbar(image, ax=ax, label="density")
    ax.set_xlabel("t (dimensionless)")
    ax.set_ylabel(r"phase $\varphi$ (rad)")
    ax.set_yticks([-np.pi, -np.pi / 2, 0.0, np.pi / 2, np.pi],
                  [r"$-\pi$", r"$-\pi/2$", "0", r"$\pi/2$", r"$\pi$"])
    if note:
        _note(ax, note)
    if title:
        ax.set_title(title)
    return save_figure(fig, path)


def plot_sync_stability(kappa: np.ndarray, growth: np.ndarray, mode_kappa: np.ndarray,
                        mode_growth: np.ndarray, path: str | Path, title: str = "") -> Path:
    """The master stability function Lambda(kappa) of the synchronous orbit (docs/model.md
    section 11), with a lattice's modes marked.

    Args:
        kappa, growth: (k,) the curve: kappa = alpha mu <= 0 and Lambda per unit time.
        mode_kappa, mode_growth: (q,) the lattice's distinct modes and their Lambda.
        path: the image file to write.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.5))
    ax.plot(kappa, growth, "-", lw=2, label=r"$\Lambda(\kappa)$")
    ax.plot(mode_kappa, mode_growth, "o", ms=4, mfc="none", label="lattice modes")
    ax.axhline(0.0, color="grey", lw=1)
    ax.set_xlabel(r"$\kappa = \alpha \mu$")
    ax.set_ylabel(r"$\Lambda$ = ln|leading multiplier| / T")
    return _finish(fig, ax, path, title)
