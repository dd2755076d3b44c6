"""The actuator model file (TOML, SI units): one source of truth for the actuator.

Required sections are ``[hysteresis]`` (thresholds [V], weights [m/V]), ``[amplifier]``
(``v_min``, ``v_max`` [V]) and ``[encoder]`` (``signal_period`` [m], ``interpolation`` counts per
period). Optional: more amplifier and encoder fields, ``[controller]`` and ``[effects.NAME]``;
``[diagnosis]`` in a model ``hil diagnose`` wrote: what its correction did on the report data
(``worse_problem``).
"""

from __future__ import annotations

import datetime
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import ModelFileError
from hil.hysteresis import check_thresholds
from hil.validate import MAX_RATE_HZ, MAX_STROKE_M, MIN_RATE_HZ, counts_range, voltage_range

DEFAULT_MODEL = Path(__file__).parent / "data" / "default_model.toml"
# an encoder that resolves the stroke in fewer counts than this measures no position a loop can
# track to (the default resolves 8.3 um in 68,000 counts)
MIN_STROKE_COUNTS = 100


# [identification] and [meta] are free-form notes (fit figures, provenance), not read by the tools;
# [diagnosis] is what the diagnosis that wrote the model saw on its report data (``worse_problem``)
NOTES = ("identification", "meta", "diagnosis")
KNOWN_SECTIONS = {"hysteresis", "amplifier", "encoder", "controller", "effects", *NOTES}


@dataclass
class Amplifier:
    """Piezo amplifier: output range [V], slew limit [V/s], DAC step [V], bandwidth [Hz] and the
    damping of a second-order output stage (``hil.physics.amplifier``)."""

    v_min: float = -250.0
    v_max: float = 250.0
    slew_rate: float = math.inf
    dac_resolution: float = 0.0
    bandwidth: float = 0.0  # 0: none
    # the bandwidth's low-pass: 0, one real pole at ``bandwidth``; > 0, a second-order low-pass of
    # natural frequency ``bandwidth`` and this damping ratio (>= 1: two real poles)
    damping: float = 0.0


@dataclass
class Encoder:
    """Interpolated sin/cos encoder: signal period [m], counts per period, noise [m rms]."""

    signal_period: float = 0.5e-6
    interpolation: int = 4096
    noise: float = 0.0
    interpolation_error: float = 0.0  # amplitude [m] of the cyclic error, one per signal period

    @property
    def resolution(self) -> float:
        """Position per count [m]."""
        return self.signal_period / self.interpolation


@dataclass
class Controller:
    """Feedback ``K(s) = beta / (s + alpha)`` [V/m, 1/s] and the loop rate [Hz]."""

    alpha: float = 10.0
    beta: float = 5.0e9
    rate: float = 1000.0
    kind: str = "lowpass"  # or "pi": kp [V/m], ki [V/(m s)]
    kp: float = 0.0
    ki: float = 0.0


@dataclass
class Model:
    """Everything the model file says about one actuator."""

    thresholds: list[float]
    weights: list[float]
    amplifier: Amplifier = field(default_factory=Amplifier)
    encoder: Encoder = field(default_factory=Encoder)
    controller: Controller = field(default_factory=Controller)
    effects: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = "<memory>"
    notes: dict[str, dict[str, Any]] = field(default_factory=dict)  # [identification], [meta]
    # [hysteresis] identified_span [V]: the inputs the weights were identified from (None: not said)
    identified_span: tuple[float, float] | None = None

    def voltage_range(self) -> tuple[float, float]:
        """The inputs [V] this model may be driven over: the amplifier's range, narrowed to the span
        its weights were identified from (widened to the rest, 0 V, where the model starts), if the
        file says it. Beyond the span the weights are a guess the data never checked."""
        lo, hi = self.amplifier.v_min, self.amplifier.v_max
        if self.identified_span is None:
            return lo, hi
        s_lo, s_hi = min(self.identified_span[0], 0.0), max(self.identified_span[1], 0.0)
        return max(lo, s_lo), min(hi, s_hi)

    def to_toml(self) -> str:
        """The model as a TOML model file."""
        lines = ["[hysteresis]"]
        lines.append(f"thresholds = {_toml_list(self.thresholds)}")
        lines.append(f"weights = {_toml_list(self.weights)}")
        if self.identified_span is not None:
            lines.append(f"identified_span = {_toml_list(self.identified_span)}  # V")
        for name, obj in (("amplifier", self.amplifier), ("encoder", self.encoder)):
            lines.append(f"\n[{name}]")
            for k, v in asdict(obj).items():
                if isinstance(v, float) and math.isinf(v):
                    continue
                lines.append(f"{k} = {_toml_value(v)}")
        lines.append("\n[controller]")
        for k, v in asdict(self.controller).items():
            lines.append(f"{k} = {_toml_value(v)}")
        for name, params in self.effects.items():
            lines.append(f"\n[effects.{name}]")
            for k, v in params.items():
                lines.append(f"{k} = {_toml_value(v)}")
        for name, table in self.notes.items():
            lines.append(f"\n[{name}]")
            for k, v in table.items():
                if v is not None:
                    lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> Path:
        from hil.files import atomic_write_text

        return atomic_write_text(path, self.to_toml())


def _toml_value(v: Any) -> str:
    """A TOML value for what a model file may hold (a note's inline table and date too)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # JSON's string escapes are TOML's basic string's
    if isinstance(v, list | tuple | np.ndarray):
        return _toml_list(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, datetime.date | datetime.time):
        return v.isoformat()
    if isinstance(v, int | np.integer):
        return str(int(v))
    x = float(v)
    return "nan" if x != x else ("inf" if x == math.inf else "-inf" if x == -math.inf else repr(x))


def _toml_list(values) -> str:
    return "[" + ", ".join(_toml_value(v) for v in values) + "]"


def _section(doc: dict, name: str, src: str, required: bool) -> dict:
    if name not in doc:
        if required:
            raise ModelFileError(f"{src}: missing required section [{name}]")
        return {}
    sec = doc[name]
    if not isinstance(sec, dict):
        raise ModelFileError(f"{src}: [{name}] must be a table")
    return sec


def _fill(cls, sec: dict, name: str, src: str, required: tuple[str, ...] = ()):
    known = set(cls.__dataclass_fields__)
    unknown = set(sec) - known
    if unknown:
        raise ModelFileError(f"{src}: unknown key(s) in [{name}]: {', '.join(sorted(unknown))}")
    for key in required:
        if key not in sec:
            raise ModelFileError(f"{src}: [{name}] needs '{key}'")
    kwargs = {}
    for key, value in sec.items():
        default = cls.__dataclass_fields__[key].default
        if isinstance(default, str):
            if not isinstance(value, str):
                raise ModelFileError(f"{src}: [{name}] {key} must be a string, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ModelFileError(f"{src}: [{name}] {key} must be a number, got {value!r}")
        elif not math.isfinite(value) and not (key == "slew_rate" and value == math.inf):
            raise ModelFileError(f"{src}: [{name}] {key} must be finite, got {value!r}")
        kwargs[key] = value
    return cls(**kwargs)


def model_from_dict(doc: dict, src: str = "<memory>") -> Model:
    """Validate a parsed model document; raise ``ModelFileError`` naming the problem."""
    from hil.effects import EFFECTS  # effect names are owned by their modules

    unknown = set(doc) - KNOWN_SECTIONS
    if unknown:
        raise ModelFileError(
            f"{src}: unknown section(s) {', '.join(sorted(unknown))}; "
            f"known: {', '.join(sorted(KNOWN_SECTIONS))}"
        )
    hyst = _section(doc, "hysteresis", src, True)
    for key in ("thresholds", "weights"):
        if key not in hyst:
            raise ModelFileError(f"{src}: [hysteresis] needs '{key}'")
        if not isinstance(hyst[key], list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in hyst[key]
        ):
            raise ModelFileError(f"{src}: [hysteresis] {key} must be a list of numbers")
    try:
        r, w = check_thresholds(hyst["thresholds"], hyst["weights"])
    except ValueError as exc:
        raise ModelFileError(f"{src}: [hysteresis] {exc}") from None
    span = _span(hyst.get("identified_span"), src)
    amp = _fill(Amplifier, _section(doc, "amplifier", src, True), "amplifier", src, ("v_min", "v_max"))
    if not amp.v_min < amp.v_max:
        raise ModelFileError(f"{src}: [amplifier] needs v_min < v_max, got {amp.v_min}, {amp.v_max}")
    lo, hi = voltage_range()
    if amp.v_min < lo or amp.v_max > hi:
        raise ModelFileError(
            f"{src}: [amplifier] v_min, v_max = {amp.v_min:g}, {amp.v_max:g} V: the AmpCommand frame "
            f"carries [{lo:g}, {hi:g}] V"
        )
    if amp.slew_rate <= 0 or amp.dac_resolution < 0 or amp.bandwidth < 0 or amp.damping < 0:
        raise ModelFileError(
            f"{src}: [amplifier] slew_rate must be > 0, dac_resolution, bandwidth and damping >= 0"
        )
    if amp.damping > 0 and amp.bandwidth == 0:
        raise ModelFileError(
            f"{src}: [amplifier] damping = {amp.damping:g} needs a bandwidth (its natural frequency)"
        )
    enc = _fill(
        Encoder, _section(doc, "encoder", src, True), "encoder", src, ("signal_period", "interpolation")
    )
    if enc.signal_period <= 0 or enc.interpolation < 1 or int(enc.interpolation) != enc.interpolation:
        raise ModelFileError(f"{src}: [encoder] needs signal_period > 0 and a positive integer interpolation")
    enc.interpolation = int(enc.interpolation)
    if enc.noise < 0 or enc.interpolation_error < 0:
        raise ModelFileError(f"{src}: [encoder] noise and interpolation_error must be >= 0")
    ctl = _fill(Controller, _section(doc, "controller", src, False), "controller", src)
    if ctl.kind not in ("lowpass", "pi"):
        raise ModelFileError(f"{src}: [controller] kind must be 'lowpass' or 'pi', got {ctl.kind!r}")
    if not MIN_RATE_HZ <= ctl.rate <= MAX_RATE_HZ or ctl.alpha < 0:
        raise ModelFileError(
            f"{src}: [controller] needs {MIN_RATE_HZ:g} <= rate <= {MAX_RATE_HZ:g} Hz (slower leaves "
            f"the node's 50 ms watchdog without a command) and alpha >= 0, got rate {ctl.rate:g}, "
            f"alpha {ctl.alpha:g}"
        )
    if ctl.beta < 0 or ctl.kp < 0 or ctl.ki < 0:
        raise ModelFileError(f"{src}: [controller] beta, kp and ki must be >= 0 (negative feedback)")
    if ctl.kind == "pi" and ctl.kp == 0 and ctl.ki == 0:
        raise ModelFileError(
            f"{src}: [controller] kind = 'pi' with kp = ki = 0 is no feedback at all: give kp [V/m] "
            "and ki [V/(m s)] (alpha and beta are the low-pass's)"
        )
    from hil.safety import stroke

    metres = stroke(r, w, amp.v_min, amp.v_max)
    if metres > MAX_STROKE_M:  # the weights' fault, not the encoder's (weights in um/V, nm/V)
        raise ModelFileError(
            f"{src}: [hysteresis] the weights (up to {float(np.max(np.abs(w))):.3g} m/V) give a stroke of "
            f"{metres:.3g} m over [{amp.v_min:g}, {amp.v_max:g}] V, beyond any piezo actuator "
            f"({MAX_STROKE_M:g} m): weights are in m/V"
        )
    reach = metres / enc.resolution
    if reach < MIN_STROKE_COUNTS:
        raise ModelFileError(
            f"{src}: [encoder] a count is {enc.resolution:.3g} m, the stroke {metres:.3g} m: "
            f"{reach:.3g} counts, fewer than {MIN_STROKE_COUNTS}: the position cannot be measured "
            "(signal_period is in m, interpolation in counts per period)"
        )
    c_lo, c_hi = counts_range()
    if reach > min(-c_lo, c_hi):
        raise ModelFileError(
            f"{src}: [encoder] the stroke is {reach:.3g} counts: the EncoderPosition frame carries "
            f"[{c_lo:.0f}, {c_hi:.0f}]"
        )
    effects = _section(doc, "effects", src, False)
    filled: dict[str, dict[str, Any]] = {}
    for name, params in effects.items():
        if name not in EFFECTS:
            raise ModelFileError(
                f"{src}: unknown effect [effects.{name}]; known: {', '.join(sorted(EFFECTS))}"
            )
        cls = EFFECTS[name]
        missing = [k for k in cls.required if isinstance(params, dict) and k not in params]
        if missing:  # a default taken silently ran a 1 ms delay where none was meant
            raise ModelFileError(
                f"{src}: [effects.{name}] needs {', '.join(missing)} (no neutral value to default to)"
            )
        try:
            filled[name] = dict(cls.from_params(params).params)  # every value used, recorded
        except (TypeError, ValueError) as exc:
            raise ModelFileError(f"{src}: [effects.{name}] {exc}") from None
    _check_position_range(src, metres, filled)
    check_effects_at_rate(src, filled, ctl.rate)
    return Model(
        thresholds=r.tolist(),
        weights=w.tolist(),
        amplifier=amp,
        encoder=enc,
        controller=ctl,
        effects=filled,
        source=src,
        notes={k: dict(_section(doc, k, src, False)) for k in NOTES if k in doc} | _diagnosis(doc, src),
        identified_span=span,
    )


def _check_position_range(src: str, stroke_m: float, effects: dict[str, dict[str, Any]]) -> None:
    """The largest position the model gives, through its static output maps (``asymmetry``) and a
    drift's offset, must fit the ``EncoderPosition`` counts (``MAX_STROKE_M``), as its stroke must."""
    from hil.effects import EFFECTS

    top = stroke_m
    if "asymmetry" in effects:
        asym = EFFECTS["asymmetry"].from_params(effects["asymmetry"])
        top = float(abs(asym.apply(np.zeros(1), np.zeros(1), np.array([stroke_m]))[0]))
    top += abs(float(effects.get("drift", {}).get("offset", 0.0)))
    if top > MAX_STROKE_M:
        names = [k for k in ("asymmetry", "drift") if k in effects]
        raise ModelFileError(
            f"{src}: [effects.{'/'.join(names)}] take the position to {top:.3g} m, beyond the "
            f"{MAX_STROKE_M:.3g} m the EncoderPosition counts carry (gains and offsets in SI units?)"
        )


# the longest delay a model may hold [s]: a transport or sensor delay of a piezo stage is micro- to
# milliseconds; a tenth of a second is already a hundred ticks at 1 kHz, which the feedforward's
# preview and the node's history would have to hold (a 10 s delay was taken as given)
MAX_DELAY_S = 0.1


def check_effects_at_rate(
    src: str, effects: dict[str, dict[str, Any]], rate: float, rate_from: str = "[controller] rate"
) -> None:
    """What the loop rate ``rate`` [Hz] cannot run: a resonance at or above the Nyquist frequency
    (sampled there it is not seen at all: the simulator ran the model without it, silently), a
    delay beyond ``MAX_DELAY_S``, and creep gains below zero (a creep follows the move: the
    diagnosis fits them >= 0, and the feedforward's creep inverse is written for them). Checked
    when a model file is read (at its own rate) and when a run is given another (``rate_from``)."""
    nyquist = 0.5 * rate
    dyn = effects.get("dynamics")
    if dyn is not None and dyn["f_n"] >= nyquist:
        raise ModelFileError(
            f"{src}: [effects.dynamics] f_n = {dyn['f_n']:g} Hz is at or above the Nyquist frequency "
            f"of the loop rate ({rate_from} {rate:g} Hz: {nyquist:g} Hz): a loop at this rate "
            "cannot see or run it (f_n in Hz?)"
        )
    delay = effects.get("delay")
    if delay is not None and delay["T"] > MAX_DELAY_S:
        raise ModelFileError(
            f"{src}: [effects.delay] T = {delay['T']:g} s is beyond {MAX_DELAY_S:g} s, no piezo "
            "stage's transport or sensor delay (T in seconds?)"
        )
    creep = effects.get("creep")
    if creep is not None and any(g < 0 for g in creep["gains"]):
        raise ModelFileError(
            f"{src}: [effects.creep] gains must be >= 0 (a creep follows the move), got {creep['gains']}"
        )


# what ``hil diagnose`` writes in [diagnosis] (``hil.diagnose.result.augmented``), by type
DIAGNOSIS_KEYS: dict[str, tuple[type, ...]] = {
    "verdict": (str,),
    "transfers": (bool,),
    "report_shrink": (int, float),
    "report_rms_before_m": (int, float),
    "report_rms_after_m": (int, float),
    "held_out": (str,),
}


def _diagnosis(doc: dict, src: str) -> dict:
    """``[diagnosis]``, checked: the tools read it (``worse_problem``), so a value they cannot read
    is refused rather than taken for 'no claim'."""
    sec = _section(doc, "diagnosis", src, False)
    if not sec:
        return {}
    unknown = set(sec) - set(DIAGNOSIS_KEYS)
    if unknown:
        raise ModelFileError(
            f"{src}: [diagnosis] unknown key(s) {', '.join(sorted(unknown))}; "
            f"known: {', '.join(DIAGNOSIS_KEYS)}"
        )
    for k, v in sec.items():
        types = DIAGNOSIS_KEYS[k]
        if not isinstance(v, types) or (bool not in types and isinstance(v, bool)):
            kind = {str: "string", bool: "boolean", int: "number"}[types[0]]
            raise ModelFileError(f"{src}: [diagnosis] {k} must be a {kind}, got {v!r}")
        if not isinstance(v, int | float) or isinstance(v, bool):
            continue
        if not (math.isfinite(v) or (k == "report_shrink" and v == -math.inf)):
            raise ModelFileError(f"{src}: [diagnosis] {k} must be a finite number, got {v!r}")
        if k.endswith("_m") and v < 0:
            raise ModelFileError(f"{src}: [diagnosis] {k} is an RMS [m], >= 0, got {v!r}")
    return {"diagnosis": dict(sec)}


def _span(value: Any, src: str) -> tuple[float, float] | None:
    """``[hysteresis] identified_span``: two finite voltages, the lower first; absent: ``None``."""
    if value is None:
        return None
    ok = isinstance(value, list) and len(value) == 2
    ok = ok and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )
    if not ok or not value[0] <= value[1]:
        raise ModelFileError(
            f"{src}: [hysteresis] identified_span must be [v_lo, v_hi] in V with v_lo <= v_hi, got {value!r}"
        )
    return float(value[0]), float(value[1])


def load_model(path: str | Path | None = None) -> Model:
    """Read a model file (default: the packaged default model)."""
    p = DEFAULT_MODEL if path is None else Path(path)
    doc = read_model_document(p)
    if "axis" in doc:  # a stage's file (``hil.stage``): not one actuator
        names = ", ".join(doc["axis"]) if isinstance(doc["axis"], dict) else "?"
        raise ModelFileError(
            f"{p}: a model file of several axes ({names}): this command takes one axis's model file "
            "(hil run, sim, tune hysteresis, diagnose, identify --stage and monitor take the stage's)"
        )
    return model_from_dict(doc, str(p))


def read_model_document(p: Path) -> dict:
    """The TOML document of the model file ``p``; ``ModelFileError`` naming the problem."""
    try:
        text = p.read_text(encoding="utf-8-sig")  # a BOM (an editor's) is not TOML
    except OSError as exc:
        raise ModelFileError(f"{p}: cannot read model file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:  # an image or any binary file given as the model
        raise ModelFileError(f"{p}: not a TOML model file (binary, or not UTF-8 text)") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{p}: not valid TOML ({exc})") from None
    return doc


def worse_problem(model: Model) -> str | None:
    """Why ``model`` must not be the feedforward as it is, or ``None``: a model ``hil diagnose``
    wrote whose correction did worse on the report data (which chose nothing) than the model it
    was diagnosed against (``[diagnosis] report_shrink`` < 0). Its corrections fitted the fit
    recording, not the rig: run the model it was diagnosed against, or diagnose a recording that
    passes the input's range more than once."""
    d = model.notes.get("diagnosis", {})
    shrink = d.get("report_shrink")
    if not isinstance(shrink, (int, float)) or isinstance(shrink, bool) or not shrink < 0:
        return None
    before, after = d.get("report_rms_before_m"), d.get("report_rms_after_m")
    figures = (
        f" (report RMS {before:.3g} m -> {after:.3g} m)"
        if isinstance(before, (int, float)) and isinstance(after, (int, float))
        else ""
    )
    return (
        f"{model.source}: [diagnosis] its correction did worse than the model it was diagnosed "
        f"against on the report data{figures}"
    )
