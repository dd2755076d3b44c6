"""The three roles of data in a diagnosis, and the checks a recording must pass first.

- ``fit``: the samples every candidate's parameters are fitted on;
- ``select``: interleaved blocks of the fit recording, never fitted, on which every choice is
  made (which effect is accepted, the search, the model order): four contiguous blocks, each
  moved within its quarter where it would see far more or far less than its share of the input's
  fast changes (``balanced_starts``), or each block as short pieces spread over the recording
  (``make_roles``' ``pieces``, not the default);
- ``report``: the samples the held-out figures come from, touched by no choice: the
  ``--validate`` recording, or else the final block of the one recording.

After the choices are made the accepted model is refitted on fit and select together (never on
report). A validation recording has its own sensor zero and its own play state at its start: both are
estimated on its warm-up, on its start up to where the input has wiped the start state of the
plays it wipes (at least 2 %, at most a quarter of it) and on four short blocks spread over it (2 %
each), which are then not part of report; the noise floor comes from the fit recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.errors import DiagnosisError
from hil.hysteresis import PrandtlIshlinskii
from hil.model import Model
from hil.physics import AmplifierModel
from hil.recording import Recording

MIN_SAMPLES = 200
# a recording whose scale is this far from the model's is in other units (y in um, t in ms), or
# of another actuator: refused before anything is fitted to it
UNIT_FACTOR = 100.0


# a loop recording may miss a few ticks (the loop was late: no row, the node held its command); at
# most this share of the rows is filled in, each gap at most ``MAX_MISSED_RUN`` ticks long (a stall
# of 10 ms was seen across processes on a loaded machine; the node's watchdog stops at 50 ms)
MAX_FILLED = 0.01
MAX_MISSED_RUN = 25


def fill_missed_ticks(rec: Recording) -> tuple[Recording, np.ndarray]:
    """A loop recording (``y_lag_samples`` in its sidecar: made by ``hil run``) with the rows of
    its missed ticks put back: ``u`` held (what the node did: it applies the last command until the
    next), ``y`` interpolated, and the mask of those rows, which play no role (they were not
    measured). Any other recording, or gaps that are not a few whole ticks, is returned as it is
    (``check_recording`` names the problem)."""
    t = rec.t
    none = np.zeros(t.size, bool)
    if rec.meta.get("y_lag_samples") is None or t.size < 3:
        return rec, none
    d = np.diff(t)
    dt = float(np.median(d))
    if not dt > 0 or not np.all(np.isfinite(d)):
        return rec, none
    m = np.rint(d / dt)
    if np.any(np.abs(d - m * dt) > 0.25 * dt) or np.any(m < 1) or np.all(m == 1):
        return rec, none
    extra = int(np.sum(m - 1))
    if m.max() - 1 > MAX_MISSED_RUN or extra > MAX_FILLED * t.size:
        return rec, none
    slot = np.concatenate([[0], np.cumsum(m)]).astype(int)  # each row's tick
    ticks = np.arange(slot[-1] + 1)
    filled = np.ones(ticks.size, bool)
    filled[slot] = False
    held = np.searchsorted(slot, ticks, side="right") - 1  # the row in force at each tick
    t_new = t[0] + (t[-1] - t[0]) * ticks / ticks[-1]
    t_new[slot] = t
    cols = {"t": t_new, "u": rec.u[held], "y": np.interp(ticks, slot, rec.y)}
    if "fresh" in rec.columns:
        cols["fresh"] = np.where(filled, 0.0, rec.columns["fresh"][held])
    out = Recording(cols, dict(rec.meta), rec.source, [*rec.notes, f"{extra} missed ticks filled in"])
    return out, filled


def unmeasured(rec: Recording, filled: np.ndarray) -> np.ndarray:
    """The rows whose ``y`` was not measured: ticks put back (``filled``) and, in a loop
    recording, the stale ticks (its ``fresh`` column 0: the encoder frame did not come, ``y`` is
    the last one held), as ``hil identify`` leaves them out. They play no role."""
    fresh = rec.columns.get("fresh")
    if fresh is None or fresh.size != filled.size:
        return filled
    return filled | (fresh == 0)


def check_recording(rec: Recording, model: Model, what: str = "recording") -> None:
    """Refuse a recording the diagnosis cannot use: too short, not finite, unevenly sampled or
    with gaps, or an input outside the model's amplifier range."""
    t, u, y = rec.t, rec.u, rec.y
    if t.size < MIN_SAMPLES:
        raise DiagnosisError(f"{rec.source}: {t.size} samples are too few to diagnose (need {MIN_SAMPLES})")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
        raise DiagnosisError(f"{rec.source}: the {what} has NaN or infinite samples")
    fresh = rec.columns.get("fresh")
    if fresh is not None and np.count_nonzero(fresh > 0.5) < MIN_SAMPLES:
        raise DiagnosisError(
            f"{rec.source}: {np.count_nonzero(fresh > 0.5)} of {t.size} samples measured (its fresh "
            f"column; the others held an old position): too few to diagnose (need {MIN_SAMPLES})"
        )
    d = np.diff(t)
    dt = float(np.median(d))
    if not dt > 0:
        raise DiagnosisError(f"{rec.source}: time does not increase")
    bad = np.abs(d - dt) > 0.25 * dt
    if np.any(bad):
        k = int(np.argmax(bad))
        raise DiagnosisError(
            f"{rec.source}: uneven sampling or a gap at t = {t[k]:.6g} s (step {d[k]:.3g} s against "
            f"{dt:.3g} s; {int(bad.sum())} such steps): the diagnosis needs evenly sampled data"
        )
    a = model.amplifier
    lo, hi = float(np.min(u)), float(np.max(u))
    tol = 0.01 * (a.v_max - a.v_min)
    if lo < a.v_min - tol or hi > a.v_max + tol:
        raise DiagnosisError(
            f"{rec.source}: the recorded input spans [{lo:.4g}, {hi:.4g}] V, outside the model's "
            f"amplifier range [{a.v_min}, {a.v_max}] V ({model.source}): wrong model file?"
        )
    rate = model.controller.rate
    if 1.0 / dt < rate / UNIT_FACTOR:
        raise DiagnosisError(
            f"{rec.source}: sampled every {dt:.4g} s ({1 / dt:.4g} Hz), under a hundredth of the model's "
            f"loop rate ({rate:g} Hz): is t in seconds (a column in ms reads as 1000 times slower)?"
        )
    # the position the model predicts from this input (its PI alone) against the recorded one
    pred = PrandtlIshlinskii(model.thresholds, model.weights).simulate(AmplifierModel(a, dt).apply(u))
    span, span_y = float(np.ptp(pred)), float(np.ptp(y))
    if span > 100 * model.encoder.resolution and not span / UNIT_FACTOR <= span_y <= span * UNIT_FACTOR:
        raise DiagnosisError(
            f"{rec.source}: y spans {span_y:.4g} m where the model predicts {span:.4g} m from this input "
            f"({model.source}): is y in metres (a column in um reads as 10^6 times larger)? wrong model file?"
        )


def check_warmup(warmup: float, rec: Recording) -> None:
    if not math.isfinite(warmup) or warmup < 0:
        raise DiagnosisError(f"--warmup must be a finite number of seconds >= 0, got {warmup}")
    live = int(np.sum(rec.t - rec.t[0] >= warmup))
    if live < MIN_SAMPLES:
        raise DiagnosisError(
            f"{rec.source}: --warmup {warmup:g} s leaves {live} samples of {rec.t.size} "
            f"(need {MIN_SAMPLES}): the warm-up must be shorter than the recording"
        )


# a select block sees its share of the input's fast changes when it holds between a third of and
# three times its share of the rows' share of them (``balanced_starts``); one moved to see them
# lands where it holds between half and twice that share
BALANCE_KEEP = 3.0
BALANCE_MOVE = 2.0


def balanced_starts(u: np.ndarray, starts: list[int], length: int, blocks: int) -> list[int]:
    """The first row of each contiguous select block, moved where needed so that every block sees
    the input's fast changes in proportion to its rows.

    Fast changes: the energy of the input's second difference [V^2] (the steps and turning points
    that ring a resonance and show a delay or a low-pass), capped at its 99.9th percentile so that
    one glitch in a recording does not own it. A block whose share of that energy is within
    ``BALANCE_KEEP`` of its share of the rows stays where it is (a sine's blocks all do); one
    outside is moved within its own ``1/blocks`` of the live rows to the nearest start where its
    share is within ``BALANCE_MOVE``; where no such start exists it stays. On a recording of steps
    and dwells the four blocks at fixed places can all fall on dwells and slow moves while the steps
    fall between them: a resonance the steps ring then owns 0.67 nm of the select RMS and 4.6 nm of
    the fit rows' (seed 108), and is lost beside an encoder error or a drift. Only the input decides
    this, never the position measured."""
    n = u.size
    if n < 3 or length < 1:
        return starts
    a = np.zeros(n)
    a[1:-1] = np.diff(u, 2) ** 2
    a = np.minimum(a, np.quantile(a, 0.999))
    c = np.concatenate([[0.0], np.cumsum(a)])
    total = c[-1]
    if not total > 0:
        return starts
    fair = length / n
    out = []
    for j, s0 in enumerate(starts):
        s0 = min(s0, n - length)
        share = (c[s0 + length] - c[s0]) / total / fair
        if 1 / BALANCE_KEEP <= share <= BALANCE_KEEP:
            out.append(s0)
            continue
        lo, hi = int(j * n / blocks), max(int(j * n / blocks), int((j + 1) * n / blocks) - length)
        cand = np.arange(lo, min(hi, n - length) + 1)
        shares = (c[cand + length] - c[cand]) / total / fair
        ok = cand[(shares >= 1 / BALANCE_MOVE) & (shares <= BALANCE_MOVE)]
        out.append(int(ok[np.argmin(np.abs(ok - s0))]) if ok.size else s0)
    return out


@dataclass
class Roles:
    """Sample indices of each role: ``fit``, ``select`` and (without a validation recording)
    ``report`` in the fit recording; ``report_validate`` and ``offset_validate`` in the validation
    recording."""

    fit: np.ndarray
    select: np.ndarray
    report: np.ndarray
    report_validate: np.ndarray | None = None
    offset_validate: np.ndarray | None = None
    # the select rows split into the blocks an effect must pay in (``search``), each a subset of
    # ``select``; none given: ``select`` is one block
    select_blocks: tuple[np.ndarray, ...] = ()

    @property
    def model_rows(self) -> np.ndarray:
        """Fit and select together: what the chosen model is finally refitted on."""
        return np.union1d(self.fit, self.select)

    def without(self, filled: np.ndarray, filled_validate: np.ndarray | None = None) -> Roles:
        """The roles without the rows of missed ticks (``fill_missed_ticks``): no role for them."""

        def keep(idx: np.ndarray, mask: np.ndarray) -> np.ndarray:
            return idx[~mask[idx]]

        rv, ov = self.report_validate, self.offset_validate
        if filled_validate is not None and rv is not None and ov is not None:
            rv, ov = keep(rv, filled_validate), keep(ov, filled_validate)
        blocks = tuple(keep(b, filled) for b in self.select_blocks)
        return Roles(
            keep(self.fit, filled), keep(self.select, filled), keep(self.report, filled), rv, ov, blocks
        )

    def summary(self, t: np.ndarray, tv: np.ndarray | None) -> dict[str, dict[str, Any]]:
        """Each role's sample count and time spans [s] (``tv``: the validation recording's times)."""

        def spans(idx: np.ndarray | None, tt: np.ndarray | None) -> list[list[float]]:
            if idx is None or idx.size == 0:
                return []
            assert tt is not None, "validation roles come with the validation recording's times"
            cut = np.flatnonzero(np.diff(idx) > 1)
            starts = np.concatenate([[idx[0]], idx[cut + 1]])
            ends = np.concatenate([idx[cut], [idx[-1]]])
            return [[float(tt[s]), float(tt[e])] for s, e in zip(starts, ends, strict=True)]

        out: dict[str, dict[str, Any]] = {
            "fit": {"samples": int(self.fit.size), "t_spans": spans(self.fit, t)},
            "select": {"samples": int(self.select.size), "t_spans": spans(self.select, t)},
        }
        if self.report_validate is None:
            out["report"] = {
                "recording": "this one",
                "samples": int(self.report.size),
                "t_spans": spans(self.report, t),
            }
        else:
            assert self.offset_validate is not None, "make_roles sets both validation roles together"
            out["report"] = {
                "recording": "validation",
                "samples": int(self.report_validate.size),
                "t_spans": spans(self.report_validate, tv),
            }
            out["validation_offset"] = {
                "samples": int(self.offset_validate.size),
                "t_spans": spans(self.offset_validate, tv),
            }
        return out


def make_roles(
    t: np.ndarray,
    warmup: float,
    tv: np.ndarray | None = None,
    *,
    select_fraction: float = 0.25,
    blocks: int = 4,
    pieces: int = 1,
    report_fraction: float = 0.2,
    horizon: int = 0,
    balance_on: np.ndarray | None = None,
) -> Roles:
    """The roles of every sample (see the module docstring); ``horizon``: the validation
    recording's ``memory_horizon``.

    The select rows are ``blocks * pieces`` equal pieces evenly spaced over the live recording,
    piece ``j`` in block ``j % blocks``; with ``pieces`` 1 (the rules were shaped on it) each block
    is one contiguous sixteenth of the recording. Those four can all fall on rests and slow moves
    while the steps fall between them: a resonance the steps ring then owns 0.67 nm of the select
    RMS and 4.6 nm of the fit's, and is lost beside an encoder error or a drift. ``balance_on``
    (the recording's input [V]; ``diagnose`` passes it unless ``select_balanced=False``) moves such
    a block within its quarter onto its share of the input's fast changes (``balanced_starts``).
    Pieces spread over the recording (``pieces`` 4, never moved) see every kind of move in every
    block, but the rules as they stand do not carry over to it (README, "The select layout")."""
    if blocks < 1 or pieces < 1:
        raise DiagnosisError(f"select blocks and pieces must be at least 1, got {blocks} and {pieces}")
    live = np.flatnonzero(t - t[0] >= warmup)
    report = np.array([], int)
    if tv is None:
        n_rep = int(round(report_fraction * live.size))
        report, live = live[live.size - n_rep :], live[: live.size - n_rep]
    n = live.size
    block = np.full(n, -1)  # each live row's select block, -1: a fit row
    k = blocks * pieces
    length = int(round(select_fraction * n / k))
    starts = [max(0, int(round((j + 0.5) * n / k - length / 2))) for j in range(k)]
    if balance_on is not None and pieces == 1:
        starts = balanced_starts(np.asarray(balance_on, float)[live], starts, length, blocks)
    for j, start in enumerate(starts):
        block[start : start + length] = j % blocks
    sel = block >= 0
    select_blocks = tuple(live[block == b] for b in range(blocks))
    roles = Roles(live[~sel], live[sel], report, select_blocks=select_blocks)
    if min(roles.fit.size, roles.select.size) < MIN_SAMPLES // 2 or (
        tv is None and report.size < MIN_SAMPLES // 2
    ):
        raise DiagnosisError(
            f"the recording leaves {roles.fit.size} fit, {roles.select.size} select and "
            f"{report.size} report samples after the warm-up: too few (need {MIN_SAMPLES // 2} each)"
        )
    if tv is not None:
        nv = tv.size
        off = np.zeros(nv, bool)
        off[tv - tv[0] < warmup] = True
        length = max(4, int(round(0.02 * nv)))
        # the first block from the start (after the warm-up) to where the input has wiped the play
        # operators' start state (``horizon``: a state it starts in shows there most;
        # ``hil.diagnose.state``), at most a quarter of the recording; the others spread over it
        live_v = np.flatnonzero(tv - tv[0] >= warmup)
        first = int(live_v[0]) if live_v.size else 0
        head = min(max(length, horizon - first), (nv - first) // 4)
        off[first : first + head] = True
        for b in range(1, 5):
            start = int(round((b + 0.5) * nv / 5 - length / 2))
            off[max(0, start) : start + length] = True
        lv = np.flatnonzero(~off & (tv - tv[0] >= warmup))
        if lv.size < MIN_SAMPLES // 2:
            raise DiagnosisError(f"the validation recording leaves {lv.size} report samples: too few")
        roles.report_validate, roles.offset_validate = lv, np.flatnonzero(off & (tv - tv[0] >= warmup))
    return roles
