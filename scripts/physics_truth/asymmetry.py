"""Static monotone nonlinearity making rising and falling branches asymmetric.
X = full loading stroke of the truth PI (output at v_max on the initial loading curve).

forms:
  poly       : output map m(x) = x + c X s(1-s)(1-2s), s = x/X  (cubic, S-shaped, monotone for
               |c| < 1; PI plus memoryless polynomial: Gu, Zhu & Zhu, IEEE TIE 61 (2014) 1583;
               Kuhnen 2003 'modified PI' superposition operator)
  saturating : output map m(x) = X (1 - exp(-k x/X)) / (1 - exp(-k))  (saturating, monotone)
  gpi        : generalised-PI envelope on the input (Al Janaideh, Rakheja & Su, Smart Mater.
               Struct. 18 (2009) 045001): v -> g(v) = v + e V [tanh(a(v/V - 1/2)) / tanh(a/2) + 1 - 2 v/V] / 2,
               before the play operators
"""

import numpy as np

FORMS = ("poly", "saturating", "gpi")


def draw(form, mag, rng, rig):
    if form == "poly":
        c = {1: (0.05, 0.1), 2: (0.12, 0.25), 3: (0.3, 0.5)}[mag]
        return {"form": form, "c": float(rng.uniform(*c) * rng.choice([-1, 1]))}
    if form == "saturating":
        k = {1: (0.04, 0.08), 2: (0.1, 0.2), 3: (0.25, 0.45)}[mag]
        return {"form": form, "k": float(rng.uniform(*k))}
    e = {1: (0.04, 0.08), 2: (0.1, 0.2), 3: (0.25, 0.4)}[mag]
    return {"form": form, "e": float(rng.uniform(*e)), "a": float(rng.uniform(2.0, 4.0))}


def describe(p):
    if p["form"] == "poly":
        return f"cubic output map x + c X s(1-s)(1-2s), s=x/X, c={p['c']:.3f}"
    if p["form"] == "saturating":
        return f"saturating output map X(1-exp(-k x/X))/(1-exp(-k)), k={p['k']:.3f}"
    return f"generalised-PI tanh envelope on the input, e={p['e']:.3f}, a={p['a']:.2f}"


def output_map(p, x, X):
    s = x / X
    if p["form"] == "poly":
        return x + p["c"] * X * s * (1 - s) * (1 - 2 * s)
    if p["form"] == "saturating":
        return X * (1 - np.exp(-p["k"] * s)) / (1 - np.exp(-p["k"]))
    return x


def input_map(p, v, V):
    if p["form"] != "gpi":
        return v
    s = v / V
    a = p["a"]
    return v + p["e"] * V * (np.tanh(a * (s - 0.5)) / np.tanh(a / 2) + 1 - 2 * s) / 2
