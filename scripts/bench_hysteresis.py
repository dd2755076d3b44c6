#!/usr/bin/env python
"""Throughput of the hysteresis core, in one run, against a plain per-sample Python loop of eq. (7).

Goals (issue 2): ``simulate`` at least 30x the plain loop at N = 16 and at least 1e7
operator-samples/s; the streaming ``step`` of PrandtlIshlinskii and InverseFeedforward at most
5 us per call at N = 4.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hil.hysteresis import InverseFeedforward, PrandtlIshlinskii


def plain_loop(u, r, w):
    """Eq. (6)-(7) per sample, per operator, in plain Python: the reference."""
    x = [max(u[0] - rj, min(u[0] + rj, 0.0)) for rj in r]
    out = []
    for uk in u:
        acc = 0.0
        for j, rj in enumerate(r):
            xj = max(uk - rj, min(uk + rj, x[j]))
            x[j] = xj
            acc += w[j] * xj
        out.append(acc)
    return out


def best(fn, repeat=3):
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--plain-samples", type=int, default=100_000, help="samples for the slow reference")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    n = a.samples
    u = np.cumsum(rng.normal(0, 2.0, n))
    u = 250 * u / np.max(np.abs(u))
    res = {"samples": n, "N": {}}
    for N in (4, 16, 64):
        r = np.linspace(0, 250, N, endpoint=False)
        w = rng.uniform(0.5, 2.0, N) * 1e-8
        pi = PrandtlIshlinskii(r, w)
        pi.simulate(u[:10])
        t_sim = best(lambda pi=pi: pi.simulate(u))
        y = pi.simulate(u)
        inv = InverseFeedforward(r, w)
        inv.run(y[:10])

        def run_inv(r=r, w=w, y=y):
            InverseFeedforward(r, w).run(y)

        t_inv = best(run_inv)
        m = a.plain_samples
        t_plain = best(lambda r=r, w=w, m=m: plain_loop(u[:m].tolist(), r.tolist(), w.tolist()), 1) * n / m
        res["N"][str(N)] = {
            "simulate_samples_per_s": n / t_sim,
            "simulate_operator_samples_per_s": n * N / t_sim,
            "exact_run_samples_per_s": n / t_inv,
            "plain_loop_samples_per_s": n / t_plain,
            "simulate_vs_plain": t_plain / t_sim,
            "exact_run_vs_plain": t_plain / t_inv,
        }
    r4 = [0.0, 62.5, 125.0, 187.5]
    w4 = [3e-8, 1.2e-8, 0.8e-8, 0.5e-8]
    pi = PrandtlIshlinskii(r4, w4)
    inv = InverseFeedforward(r4, w4)
    m = 200_000
    us = u[:m].tolist()
    ys = PrandtlIshlinskii(r4, w4).simulate(u[:m]).tolist()
    step = pi.step
    t0 = time.perf_counter()
    for v in us:
        step(v)
    t_step = (time.perf_counter() - t0) / m
    istep = inv.step
    t0 = time.perf_counter()
    for v in ys:
        istep(v)
    t_istep = (time.perf_counter() - t0) / m
    res["step_us"] = {"PrandtlIshlinskii_N4": t_step * 1e6, "InverseFeedforward_N4": t_istep * 1e6}
    g16 = res["N"]["16"]
    res["goals"] = {
        "simulate_vs_plain_N16>=30": g16["simulate_vs_plain"] >= 30,
        "operator_samples_per_s_N16>=1e7": g16["simulate_operator_samples_per_s"] >= 1e7,
        "step_us_N4<=5": max(res["step_us"].values()) <= 5,
    }
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for N, v in res["N"].items():
            print(
                f"N={N:>3}: simulate {v['simulate_samples_per_s']:.3g} samples/s "
                f"({v['simulate_vs_plain']:.0f}x plain), exact run {v['exact_run_samples_per_s']:.3g}/s"
            )
        print(f"step: {res['step_us']}")
        print(f"goals: {res['goals']}")
    return res


if __name__ == "__main__":
    main()
