"""The result of a diagnosis: a plain data object, its strict JSON form, and the augmented model.

The JSON document (``Diagnosis.to_json``, ``hil diagnose --json``) has these fields:

- ``verdict``: the first physical effect accepted, else ``weights``, else ``none`` (the residual
  at the noise floor, or following neither the input nor its rate and not far above the floor) or
  ``unexplained`` (something is there that no candidate explains);
- ``effects``: every accepted name, the strongest first (``weights``: the PI weights' own refit);
- ``transfers``: whether the chosen correction holds on the report data, which took part in no
  choice: true when its report shrink is >= 0, at least half its select shrink and no smaller than
  the plain weight refit's; false otherwise (do not trust the correction as it is); null when no
  correction was chosen. The figures and reasons are in ``how_far.transfer``;
- ``candidates``: each candidate alone beside the weights, on select data; ``steps``: the search's
  steps (what was tried, accepted or eliminated and why);
- ``contributions``: each accepted effect's parameters and own share (alone beyond a weight refit,
  and what the final model loses without it), on select and report data;
- ``how_far``: report-data figures: RMS before (nominal), with the weight refit alone and after
  [m], ``shrink`` (``1 - after / before``), the noise floor, the gap above it before and after and
  the share closed, by regime, and ``transfer`` (``select_shrink``, ``report_shrink``,
  ``weights_report_shrink``, ``transfers``, ``reasons``);
- ``roles``: which samples fitted, selected and reported; ``start_state``: each recording's play
  state at its start (virgin or estimated);
- ``where``, ``by_regime``, ``spectrum``, ``cross_correlation``: where the nominal's residual lies;
- ``offset_m`` (the sensor offset fitted), ``lag_samples``, ``effective_samples``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hil.diagnose.fit import Fit, jsonable
from hil.model import Model
from hil.recording import strict_json


@dataclass
class Diagnosis:
    """What ``diagnose`` found. ``how_far`` figures are on report data (touched by no choice);
    ``candidates`` and ``steps`` on select data; ``contributions`` give each accepted effect's own
    share (alone beyond a weight refit, and what the final model loses without it)."""

    verdict: str
    effects: list[str]
    # whether the chosen correction holds on the report data (``pays.transfer``); None: none chosen
    transfers: bool | None
    candidates: list[dict]
    steps: list[dict]
    contributions: list[dict]
    how_far: dict
    roles: dict
    where: list[dict]
    by_regime: dict
    spectrum: dict
    cross_correlation: dict
    offset_m: float
    lag_samples: int
    effective_samples: float
    model: Model = field(repr=False)
    arrays: dict = field(repr=False, default_factory=dict)
    # the play operators' state at each recording's start: virgin, or estimated (``hil.diagnose.state``)
    start_state: dict = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """A strict JSON document (no NaN or infinity: ``null`` instead)."""
        doc = {
            k: getattr(self, k)
            for k in (
                "verdict",
                "effects",
                "transfers",
                "candidates",
                "steps",
                "contributions",
                "how_far",
                "roles",
                "where",
                "by_regime",
                "spectrum",
                "cross_correlation",
                "offset_m",
                "lag_samples",
                "effective_samples",
                "start_state",
            )
        }
        return strict_json(doc)

    def write_model(
        self, path: str | Path, *, force: bool = False, inputs: Iterable[str | Path | None] = ()
    ) -> Path:
        """Write the augmented model file; never over an input, nor over an existing file unless
        ``force``."""
        from hil.files import check_outputs

        p = Path(path)
        check_outputs(
            {"the augmented model": p}, {f"input {i + 1}": s for i, s in enumerate(inputs)}, force=force
        )
        return self.model.save(p)  # atomic


def augmented(
    model: Model,
    fit: Fit,
    how_far: dict | None = None,
    verdict: str | None = None,
    transfers: bool | None = None,
    sample_rate: float | None = None,
) -> Model:
    """The model with the fitted weights (on the ``thresholds`` candidate's grid, when chosen),
    effects and amplifier bandwidth; its ``[diagnosis]`` section says what the correction did on
    the report data (``how_far``; read by ``hil.model.worse_problem``). A resonance fitted on a
    recording sampled at ``sample_rate`` [Hz] that the model's loop rate cannot run (at or above
    its Nyquist frequency) takes the recording's rate as the model's ``[controller] rate``: that is
    the rate it was seen at (and a loop at the model's rate would not run the mode at all)."""
    effects = dict(model.effects)
    for eff in fit.effects:
        effects[eff.name] = jsonable(eff.params)
    notes = dict(model.notes)
    notes["meta"] = {**notes.get("meta", {}), "diagnosis_sensor_offset_m": fit.offset}
    ctl = model.controller
    f_n = effects.get("dynamics", {}).get("f_n")
    if f_n is not None and sample_rate is not None and f_n >= 0.5 * ctl.rate and sample_rate > ctl.rate:
        notes["meta"]["diagnosis_controller_rate_was_hz"] = ctl.rate
        ctl = replace(ctl, rate=float(sample_rate))
    if how_far is not None:  # replaces the section of a model diagnosed before
        figures = {
            "report_shrink": float(how_far["shrink"]),
            "report_rms_before_m": float(how_far["rms_before"]),
            "report_rms_after_m": float(how_far["rms_after"]),
        }
        notes["diagnosis"] = {
            "verdict": verdict,
            "transfers": transfers,  # None (no correction chosen): not written
            **{k: v for k, v in figures.items() if math.isfinite(v)},  # a NaN is no figure
            "held_out": str(how_far["held_out"]),
        }
    amp = model.amplifier
    if fit.bandwidth is not None:  # the amplifier's low-pass, as the diagnosis fitted it
        amp = replace(amp, bandwidth=float(fit.bandwidth[0]), damping=float(fit.bandwidth[1]))
    return replace(
        model,
        thresholds=model.thresholds if fit.thresholds is None else [float(r) for r in fit.thresholds],
        weights=[float(w) for w in fit.weights],
        effects=effects,
        amplifier=amp,
        controller=ctl,
        notes=notes,
        source=f"{model.source} (augmented by hil diagnose)",
    )
