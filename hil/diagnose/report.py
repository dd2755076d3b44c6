"""``hil diagnose --report DIR``: plots and a short Markdown summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hil.diagnose.result import Diagnosis
from hil.files import claim_folder
from hil.plots import plt  # the Agg backend, set once there


def write_report(result: Diagnosis, out: str | Path, title: str = "") -> list[Path]:
    """The figures and ``summary.md`` of ``result`` in directory ``out``; the files written."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    claim_folder(out)
    a = result.arrays
    t, u, y = a["t"], a["u"], a["y"]
    files = []
    # residual over time, regions marked
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(t, a["residual"] * 1e9, lw=0.7, label="residual, nominal model")
    ax.plot(t, a["residual_after"] * 1e9, lw=0.7, label="residual, with the accepted effects")
    held = a["held"]
    if held.size:
        ax.plot(t[held], np.full(held.size, ax.get_ylim()[0]), "|", color="0.5", ms=3, label="held out")
    for i, reg in enumerate(result.where[:5]):
        ax.axvspan(reg["t_start"], reg["t_end"], color="orange", alpha=0.15)
        ax.text(reg["t_start"], ax.get_ylim()[1] * 0.9, str(i + 1), fontsize=7)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y - y_sim [nm]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax.set_title(title or "residual over time (shaded: the regions with the largest share)", fontsize=9)
    fig.tight_layout()
    files.append(_save(fig, out / "residual.png"))
    # spectrum against the noise floor
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.loglog(a["f"][1:], a["psd"][1:], lw=0.8, label="residual, nominal")
    ax.loglog(a["f"][1:], a["psd_after"][1:], lw=0.8, label="residual, after")
    ax.axhline(a["floor_psd"], color="k", ls="--", lw=0.8, label="noise floor")
    ax.set_xlabel("f [Hz]")
    ax.set_ylabel("PSD [m^2/Hz]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    files.append(_save(fig, out / "spectrum.png"))
    # loops: measured and simulated, before and after
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True)
    for ax, key, name in ((axes[0], "y_nominal", "nominal model"), (axes[1], "y_after", "with the effects")):
        ax.plot(u, y * 1e6, lw=0.6, label="measured")
        ax.plot(u, a[key] * 1e6, lw=0.6, label=name)
        ax.set_xlabel("u [V]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y [um]")
    fig.tight_layout()
    files.append(_save(fig, out / "loops.png"))
    md = out / "summary.md"
    md.write_text(summary_markdown(result, title))
    files.append(md)
    return files


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary_markdown(result: Diagnosis, title: str = "") -> str:
    """The Markdown summary of ``result``: verdict, figures, candidates, where."""
    hf = result.how_far
    nm = 1e9
    lines = [f"# Sim-to-real diagnosis{': ' + title if title else ''}", ""]
    lines.append(f"**Verdict: {result.verdict}**; accepted effects: {', '.join(result.effects) or 'none'}.")
    lines.append("")
    shrink = round(hf["shrink"], 2) + 0.0  # a rounded -0.001 printed as '-0%'
    lines.append(
        f"Held-out RMS ({hf['held_out']}): {hf['rms_before'] * nm:.3g} nm with the nominal model, "
        f"{hf['rms_after'] * nm:.3g} nm with the accepted effects (shrink {shrink:.0%}); noise floor "
        f"{hf['noise_floor'] * nm:.3g} nm; {hf['gap_closed']:.0%} of the gap above the floor closed; "
        f"what remains is {hf['remaining_over_floor']:.2f}x the floor."
    )
    lines.append("")
    for name, st in result.start_state.items():
        if not st["virgin"]:
            which = "The recording" if name == "recording" else f"The {name} recording"
            lines.append(
                f"{which} starts where an earlier run left the actuator, not in the virgin state: "
                f"its play state was estimated ({', '.join(f'{z:.4g}' for z in st['state_V'])} V), "
                "and the nominal model above starts there."
            )
            lines.append("")
    lines.append(
        "Own contribution of each accepted effect (alone beyond a weight refit; lost without it): "
        + "; ".join(
            f"{c['effect']} {c['alone_shrink_report']:.0%} / {c['loss_without_report']:.0%}"
            for c in result.contributions
        )
        + "."
    )
    lines += [
        "",
        "## Candidates (weights refit, and each effect beyond it, on select data)",
        "",
        "| effect | RMS before [nm] | RMS after [nm] | shrink | dBIC | accepted |",
        "|---|---|---|---|---|---|",
    ]
    for c in result.candidates:
        if "error" in c:
            lines.append(f"| {c['effect']} | - | - | - | - | fit failed: {c['error']} |")
            continue
        lines.append(
            f"| {c['effect']} | {c['rms_before'] * nm:.3g} | {c['rms_after'] * nm:.3g} | {c['shrink']:.0%} | "
            f"{c['delta_bic']:.1f} | {'yes' if c['accepted'] else 'no'} |"
        )
    lines += [
        "",
        "## Where the residual lies",
        "",
        "| t [s] | regime | RMS [nm] | share | RMS after [nm] |",
        "|---|---|---|---|---|",
    ]
    for r in result.where:
        lines.append(
            f"| {r['t_start']:.2f} - {r['t_end']:.2f} | {r['regime']} | {r['rms'] * nm:.3g} | "
            f"{r['share']:.0%} | {r['rms_after'] * nm:.3g} |"
        )
    sp, xc = result.spectrum, result.cross_correlation
    lines += [
        "",
        f"Spectrum: peak at {sp['peak_hz']:.3g} Hz, {sp['peak_over_floor']:.3g}x the noise floor. "
        f"Cross-correlation with u: {xc['u']['value']:+.2f} at {xc['u']['at_lag_s'] * 1e3:.1f} ms; "
        f"with its rate: {xc['rate']['value']:+.2f} at {xc['rate']['at_lag_s'] * 1e3:.1f} ms.",
        "",
    ]
    return "\n".join(lines)
