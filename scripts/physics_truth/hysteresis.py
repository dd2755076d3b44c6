"""The truth's rate-independent hysteresis versus the user's nominal model.

weights (same thresholds, weights off by 5-30 %):
  gain   : all weights scaled by (1+e)                  (a gain/calibration error)
  random : each weight scaled by (1+e_j), e_j random    (an imperfect identification)
  tilt   : e_j linear in j, from -e to +e               (shape error of the loop)
thresholds (truth grid differs from the nominal grid; the nominal weights are the classical
non-negative least-squares identification on the nominal grid, so the best fit is short):
  finer      : truth has 2-3x as many equidistant thresholds, weights with a ripple
  shifted    : truth thresholds r_j + s*dr, s 0.15-0.5 of the grid step (r_1 = 0 kept)
  nonuniform : truth thresholds r_j = V (j/M)^p, p 1.1-1.9 (dense at low voltage), other count M
Identification input: full loading then decaying triangles (Kuhnen 2003; the paper's Sec. V
staircase of amplitudes serves the same purpose).
"""

import numpy as np

from .pi import fit_weights_nnls, pi_output
from .trajectories import identification_input

WEIGHT_FORMS = ("gain", "random", "tilt")
THRESHOLD_FORMS = ("finer", "shifted", "nonuniform")


def draw_weights(form, mag, rng, rig):
    e = {1: (0.05, 0.1), 2: (0.12, 0.2), 3: (0.22, 0.3)}[mag]
    N = len(rig["thresholds"])
    if form == "gain":
        f = np.full(N, rng.uniform(*e) * rng.choice([-1, 1]))
    elif form == "random":
        f = rng.uniform(*e, N) * rng.choice([-1, 1], N)
    else:
        f = np.linspace(-1, 1, N) * rng.uniform(*e) * rng.choice([-1, 1])
    w_true = np.asarray(rig["weights"]) * (1 + f)
    return {"form": form, "rel_error": f.tolist(), "weights_truth": w_true.tolist()}


def describe_weights(p):
    return (
        f"weight error ({p['form']}): truth w_j = nominal w_j (1+e_j), e=["
        + ",".join(f"{v:+.3f}" for v in p["rel_error"])
        + "]"
    )


def draw_thresholds(form, mag, rng, rig):
    V = rig["v_max"]
    N = len(rig["thresholds"])
    w_nom = np.asarray(rig["weights"])
    amp = {1: (0.15, 0.3), 2: (0.35, 0.6), 3: (0.7, 1.0)}[mag]
    if form == "finer":
        m = int(rng.integers(2, 4))
        M = N * m
        r = np.arange(M) * V / M
        ripple = 1 + rng.uniform(*amp) * np.cos(np.pi * np.arange(M))  # alternating
        base = np.interp(r, rig["thresholds"], w_nom) / m
        w = base * ripple
    elif form == "shifted":
        dr = V / N
        sh = rng.uniform(*{1: (0.15, 0.25), 2: (0.25, 0.35), 3: (0.4, 0.5)}[mag]) * dr
        r = np.concatenate(([0.0], np.asarray(rig["thresholds"][1:]) + sh))
        r = r[r < V]
        w = w_nom[: r.size].copy()
    else:
        M = int(rng.integers(N + 1, 2 * N + 1))
        pexp = 1.0 + rng.uniform(*{1: (0.1, 0.2), 2: (0.25, 0.45), 3: (0.5, 0.9)}[mag])
        r = V * (np.arange(M) / M) ** pexp
        w = np.interp(r, rig["thresholds"], w_nom) * np.gradient(r) / (V / N)
    w = np.maximum(w, 0.02 * w.max())
    w[0] = max(w[0], 0.2 * w.max())
    # keep the truth's stroke equal to the nominal stroke
    from .pi import loading_stroke

    s0 = loading_stroke(rig["thresholds"], w_nom, V)
    w = w * s0 / loading_stroke(r, w, V)
    u_id = identification_input(V)
    w_fit = fit_weights_nnls(u_id, pi_output(u_id, r, w), rig["thresholds"])
    w_fit[0] = max(w_fit[0], 1e-3 * w_fit.max())  # the model contract needs w_1 > 0
    return {
        "form": form,
        "thresholds_truth": r.tolist(),
        "weights_truth": w.tolist(),
        "weights_nominal_fit": w_fit.tolist(),
    }


def describe_thresholds(p):
    return (
        f"threshold grid ({p['form']}): truth has {len(p['thresholds_truth'])} thresholds ["
        + ",".join(f"{v:.2f}" for v in p["thresholds_truth"])
        + "] V; nominal = NNLS fit on the nominal grid"
    )
