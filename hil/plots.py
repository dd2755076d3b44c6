"""Figures (matplotlib, Agg backend): the paper's Fig. 4-6 for Example 2 and loop error traces."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil.hysteresis import PrandtlIshlinskii  # noqa: E402
from hil.recording import Recording  # noqa: E402

EXAMPLE2_THRESHOLDS = (0.0, 1.0, 2.0, 3.0)
EXAMPLE2_WEIGHTS = (1.0, 1.5, 2.0, 2.5)
EXAMPLE2_TURNS = (0.0, 5.0, -4.0, 3.0, -2.0, 1.0, 0.0)  # input at t0..t6, one unit of time apart


def example2_input(samples_per_section: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Triangular input of Example 2 (Fig. 4): six monotone sections."""
    n = len(EXAMPLE2_TURNS) - 1
    t = np.linspace(0.0, n, n * samples_per_section + 1)
    return t, np.interp(t, np.arange(n + 1), EXAMPLE2_TURNS)


def example2(out: str | Path) -> list[Path]:
    """Draw Fig. 4 (input), Fig. 5 (output) and Fig. 6 (loop), threshold crossings marked."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t, u = example2_input()
    pi = PrandtlIshlinskii(EXAMPLE2_THRESHOLDS, EXAMPLE2_WEIGHTS)
    y = pi.simulate(u)
    x = pi.plays(u)
    # a threshold crossing: operator j starts being dragged (its output starts to move)
    moving = np.vstack([np.zeros((1, x.shape[1]), bool), np.abs(np.diff(x, axis=0)) > 0])
    starts = moving & ~np.vstack([np.zeros((1, x.shape[1]), bool), moving[:-1]])
    cross = np.flatnonzero(starts[:, 1:].any(axis=1))
    turns = np.arange(len(EXAMPLE2_TURNS))
    colors = plt.cm.tab10(np.arange(len(turns) - 1))
    sec = np.minimum(np.floor(t).astype(int), len(turns) - 2)
    files = []
    for name, xs, ys, xl, yl in (
        ("fig4_input.png", t, u, "t", "u(t)"),
        ("fig5_output.png", t, y, "t", "y(t)"),
        ("fig6_loop.png", u, y, "u", "y"),
    ):
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for i in range(len(turns) - 1):
            m = sec == i
            ax.plot(xs[m], ys[m], color=colors[i], label=f"[t{i}, t{i + 1})")
        if name != "fig4_input.png":
            ax.plot(xs[cross], ys[cross], "k.", label="threshold crossed")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title("Example 2: N = 4, r = 0,1,2,3, w = 1,1.5,2,2.5", fontsize=8)
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=120)
        plt.close(fig)
        files.append(p)
    return files


def error_traces(
    path: str | Path,
    runs: dict[str, tuple[np.ndarray, np.ndarray]],
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    title: str = "",
) -> Path:
    """Error over time for several runs (Fig. 8 style); ``runs[label] = (t, e)`` in s and m.

    With three or more runs a second panel zooms on all but the first (the feedback-only case).
    """
    labels = list(runs)
    panels = [labels, labels[1:]] if len(labels) >= 3 else [labels]
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 3.4 * len(panels)), squeeze=False)
    colors = {lab: plt.cm.tab10(i) for i, lab in enumerate(labels)}
    for ax, subset in zip(axes[:, 0], panels, strict=True):
        if reference is not None:
            t, r = reference
            peak = max(max(np.nanmax(np.abs(runs[lab][1])) for lab in subset), 1e-12)
            scale = peak / max(np.ptp(r), 1e-12)
            ax.plot(t, (r - r.min()) * scale * 1e9, color="0.6", lw=1, label="reference (scaled)")
        for lab in subset:
            t, e = runs[lab]
            ax.plot(t, e * 1e9, lw=1, label=lab, color=colors[lab])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("e [nm]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def tuning_errors(
    path: str | Path, steps: list, traces: list[tuple[str, np.ndarray]], dt: float, title: str
) -> Path:
    """The error of every tuning experiment, one after another, coloured by the parameter tuned
    (Fig. 2 and Fig. 7); ``steps`` are ``TuningStep``s, ``traces[i] = (label, e)`` with ``e`` [m]
    per tick of ``dt`` [s]."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    t0 = 0.0
    params = sorted({s.parameter for s in steps}, key=lambda p: (len(p), p))
    colors = {p: plt.cm.tab10(i % 10) for i, p in enumerate(params)}
    for step, (_, e) in zip(steps, traces, strict=True):
        t = t0 + np.arange(e.size) * dt
        ax.plot(t, e * 1e9, color=colors[step.parameter], lw=0.8)
        t0 = t[-1] + dt
    for p in params:
        ax.plot([], [], color=colors[p], label=f"tuning {p}")
    ax.set_xlabel("experiments, one after another [s]")
    ax.set_ylabel("e [nm]")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def tracking_error(rec: Recording) -> np.ndarray | None:
    """The recording's error [m]: its ``e`` column, else ``y_ref - y``, else ``None``; NaN on
    the samples its ``fresh`` column marks held (0): a held ``y`` measured nothing, as in
    ``hil run``'s statistics."""
    if "e" in rec.columns:
        e = np.array(rec["e"], float)
    elif "y_ref" in rec.columns:
        e = np.asarray(rec["y_ref"], float) - np.asarray(rec["y"], float)
    else:
        return None
    if "fresh" in rec.columns:
        e[np.asarray(rec["fresh"], float) == 0] = np.nan
    return e


def plot_recordings(recordings: dict[str, Recording], out: str | Path, title: str = "") -> Path:
    """One figure for one or more recordings, overlaid (``recordings[label] = Recording``):
    ``u``, ``y`` with ``y_ref``, and the error over time; the input-output loop ``y(u)``; the
    error histogram. Recordings without ``y_ref`` (a CAN log, a raw data set) leave the error
    panels to the others. Returns the image's path (PNG, or any suffix matplotlib writes)."""
    if not recordings:
        raise ValueError("plot_recordings needs at least one recording")
    fig, axes = plt.subplots(3, 2, figsize=(11, 9))
    (ax_u, ax_loop), (ax_y, ax_hist), (ax_e, ax_note) = axes
    colors = {lab: plt.cm.tab10(i % 10) for i, lab in enumerate(recordings)}
    errors = {}
    for lab, rec in recordings.items():
        c = colors[lab]
        t, u, y = rec.t, rec.u, rec.y
        ax_u.plot(t, u, color=c, lw=0.9, label=lab)
        ax_y.plot(t, y * 1e6, color=c, lw=0.9, label=f"{lab}: y")
        if "y_ref" in rec.columns:
            ax_y.plot(t, rec["y_ref"] * 1e6, color=c, lw=0.9, ls="--", label=f"{lab}: y_ref")
        ax_loop.plot(u, y * 1e6, color=c, lw=0.8, label=lab)
        e = tracking_error(rec)
        if e is not None:
            ok = np.isfinite(e)
            errors[lab] = e[ok]
            ax_e.plot(t[ok], e[ok] * 1e9, color=c, lw=0.8, label=lab)
    if errors:
        allv = np.concatenate(list(errors.values())) * 1e9
        lo, hi = (float(np.min(allv)), float(np.max(allv))) if allv.size else (-1.0, 1.0)
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 51)
        for lab, e in errors.items():
            ax_hist.hist(e * 1e9, bins=bins, color=colors[lab], alpha=0.5, label=lab)
    for ax, text in ((ax_e, "no y_ref: no tracking error"), (ax_hist, "no y_ref: no tracking error")):
        if not errors:
            ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    # the error over the measured (fresh) samples only, as hil run's statistics
    rows = ["recording            samples    fresh   rms e [nm]   max |e| [nm]"]
    for lab, rec in recordings.items():
        e = errors.get(lab)
        rms = f"{np.sqrt(np.mean(e**2)) * 1e9:10.2f}" if e is not None and e.size else "         -"
        mx = f"{np.max(np.abs(e)) * 1e9:12.2f}" if e is not None and e.size else "           -"
        fresh = f"{e.size:8d}" if e is not None else "       -"
        rows.append(f"{lab[:20]:20s} {rec.t.size:8d} {fresh} {rms}   {mx}")
    ax_note.axis("off")
    ax_note.text(
        0.0, 1.0, "\n".join(rows), va="top", family="monospace", fontsize=8, transform=ax_note.transAxes
    )
    for ax, xl, yl in (
        (ax_u, "t [s]", "u [V]"),
        (ax_y, "t [s]", "y, y_ref [um]"),
        (ax_e, "t [s]", "e [nm]"),
        (ax_loop, "u [V]", "y [um]"),
        (ax_hist, "e [nm]", "ticks"),
    ):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(title or ", ".join(recordings), fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def plot_xy(
    x: Recording, y: Recording, out: str | Path, title: str = "", names: tuple[str, str] = ("x", "y")
) -> Path:
    """The path of two axes of one run (``x``, ``y``: their recordings): the reference and the
    measured position in the plane, and the distance between them over time [nm] (the path's
    contour error as the two axes' errors make it)."""
    n = min(x.t.size, y.t.size)
    if n < 2:
        raise ValueError("plot_xy needs two recordings of at least two samples each")
    fig, (ax_p, ax_e) = plt.subplots(1, 2, figsize=(11, 5))
    if "y_ref" in x.columns and "y_ref" in y.columns:
        ax_p.plot(x["y_ref"][:n] * 1e6, y["y_ref"][:n] * 1e6, "k--", lw=0.8, label="reference")
        dist = np.hypot(x["y_ref"][:n] - x.y[:n], y["y_ref"][:n] - y.y[:n])
        ax_e.plot(x.t[:n], dist * 1e9, lw=0.8)
        ax_e.set_title(f"distance to the reference (rms {np.sqrt(np.mean(dist**2)) * 1e9:.2f} nm)")
    else:
        ax_e.text(0.5, 0.5, "no y_ref: no distance", ha="center", va="center", transform=ax_e.transAxes)
    ax_p.plot(x.y[:n] * 1e6, y.y[:n] * 1e6, lw=0.8, label="measured")
    ax_p.set_xlabel(f"{names[0]} [um]")
    ax_p.set_ylabel(f"{names[1]} [um]")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.legend(loc="best", fontsize=8)
    ax_e.set_xlabel("t [s]")
    ax_e.set_ylabel("[nm]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
