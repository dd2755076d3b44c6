"""mkdocs hooks: the parts of the site generated from the code at build time, so they cannot drift.

A page asks for a generated part with an HTML comment on a line of its own:

- ``<!-- hil:cli -->``: every ``hil`` subcommand's ``--help``, from ``hil.cli.build_parser()``;
- ``<!-- hil:stops -->``: every exception a run or a command stops with, from ``hil.errors``, with
  its exit code and its docstring's first sentence;
- ``<!-- hil:api -->``: each public name of ``hil`` (``hil._EXPORTS``): a one-line summary table,
  then its reference from the docstrings (mkdocstrings);
- ``<!-- hil:bench NAME -->``: the table of ``docs/benchmarks/NAME.json`` (written by
  ``docs/benchmarks/record.py``: the command, the machine and the script's ``--json`` output); a
  missing file renders as a note naming the command that writes it.

The functions are importable (``tests/test_docs.py`` checks the CLI reference covers the parser).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parent
BENCH = DOCS / "benchmarks"
HELP_COLUMNS = 100  # argparse wraps --help to the terminal: a fixed width, so the page is stable

_MARK = re.compile(r"^<!-- hil:(\w+)(?: (\S+))? -->$", re.M)


# --------------------------------------------------------------------------- the command line


@contextmanager
def _columns(width: int):
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def commands(parser: argparse.ArgumentParser | None = None) -> list[tuple[str, argparse.ArgumentParser, str]]:
    """Every command of the parser, depth first: ``(prog, parser, one-line help)``, the top first."""
    if parser is None:
        from hil.cli import build_parser

        parser = build_parser()
    out = [(parser.prog, parser, parser.description or "")]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                for prog, p, h in commands(sub):
                    if p is sub:
                        h = helps.get(name, "") or (sub.description or "")
                    out.append((prog, p, h))
    return out


def cli_reference(parser: argparse.ArgumentParser | None = None) -> str:
    """Markdown: an index of the commands, then each command's ``--help`` exactly as printed."""
    cmds = commands(parser)
    lines = ["| command | what |", "|---|---|"]
    for prog, _, h in cmds[1:]:
        lines.append(f"| [`{prog}`](#{_anchor(prog)}) | {_cell(h)} |")
    with _columns(HELP_COLUMNS):
        for prog, p, _ in cmds:
            head = f"## `{prog}` {{ #{_anchor(prog)} }}"
            lines += ["", head, "", "```text", p.format_help().rstrip(), "```"]
    return "\n".join(lines) + "\n"


def _anchor(prog: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", prog.lower()).strip("-")


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _summary(obj: object) -> str:
    """The first sentence of ``obj``'s docstring, on one line."""
    doc = inspect.getdoc(obj) or ""
    first = " ".join(doc.split("\n\n", 1)[0].split())
    # a sentence ends before a capital letter (not at "eq. (6)", "e.g. ``x``")
    m = re.match(r"(.+?[.!?])(?=\s+[A-Z]|\s*$)", first)
    return m.group(1) if m else first


# --------------------------------------------------------------------------- stops and exit codes


def stops() -> str:
    """Markdown: every exception of ``hil.errors`` with the exit code the ``hil`` command gives it."""
    from hil import errors

    rows = ["| name | exit code | kind | what |", "|---|---|---|---|"]
    classes = [c for c in vars(errors).values() if isinstance(c, type) and issubclass(c, errors.HilError)]
    classes.sort(
        key=lambda c: (not issubclass(c, errors.LoopError), issubclass(c, errors.BadInput), c.__name__)
    )
    for c in classes:
        if issubclass(c, errors.BadInput):
            code, kind = 2, "bad input"
        elif issubclass(c, errors.RunError):
            code = 1
            stopped = issubclass(c, (errors.LoopError, errors.BusError))
            kind = "run stopped (`stop_reason`)" if stopped else "run"
        else:
            code, kind = "-", "root"
        rows.append(f"| `{c.__name__}` | {code} | {kind} | {_cell(_summary(c))} |")
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------- effects


def effects() -> str:
    """Markdown: every ``[effects.NAME]`` with its parameters, the ones a model file must give, the
    defaults of the others, and its module's first two paragraphs (units)."""
    import importlib

    from hil.effects import EFFECTS

    rows = ["| `[effects.NAME]` | must give | may give (default) | what (units) |", "|---|---|---|---|"]
    for name in sorted(EFFECTS):
        cls = EFFECTS[name]
        need = ", ".join(f"`{k}`" for k in cls.required) or "-"
        rest = ", ".join(
            f"`{k}` ({_fmt(v) or '[]'})" for k, v in cls.defaults.items() if k not in cls.required
        )
        # the module's first two paragraphs: the effect, its formula and units
        paragraphs = (importlib.import_module(cls.__module__).__doc__ or "").strip().split("\n\n")
        doc = " ".join(paragraphs[:2])
        rows.append(f"| `{name}` | {need} | {rest or '-'} | {_cell(' '.join(doc.split()))} |")
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------- the Python API


def api() -> str:
    """Markdown: the public names of ``hil`` with a one-line summary each, then their reference."""
    import hil

    rows = ["| name | module | summary |", "|---|---|---|"]
    blocks = []
    for name, module in hil._EXPORTS.items():
        obj = getattr(hil, name)
        rows.append(f"| [`{name}`](#{module}.{name}) | `{module}` | {_cell(_summary(obj))} |")
        blocks.append(f"::: {module}.{name}")
    return "\n".join(rows) + "\n\n" + "\n\n".join(blocks) + "\n"


# --------------------------------------------------------------------------- benchmarks


def _flatten(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(value, dict):
        out: list[tuple[str, Any]] = []
        for k, v in value.items():
            out += _flatten(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        out = []
        for i, v in enumerate(value):
            out += _flatten(v, f"{prefix}[{i}]")
        return out
    return [(prefix, value)]


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return {True: "yes", False: "no", None: "-"}[v]
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def bench(name: str) -> str:
    """Markdown: the table of ``docs/benchmarks/NAME.json``, or a note when it was not recorded."""
    path = BENCH / f"{name}.json"
    if not path.exists():
        return (
            f'!!! note "Not recorded in this tree"\n    `docs/benchmarks/{name}.json` is absent: '
            f"`python docs/benchmarks/record.py scripts/{name}.py` writes it (the script's `--json` "
            "output, with the command and the machine), and this page renders it.\n"
        )
    doc = json.loads(path.read_text())
    m = doc.get("machine", {})
    lines = [
        f"Command: `{doc.get('command', '?')}`",
        "",
        "Machine: " + ", ".join(f"{k} {_fmt(v)}" for k, v in m.items()),
    ]
    result = {k: v for k, v in doc.get("result", {}).items() if k != "rows"}
    if isinstance(result.get("rigs"), dict):  # a comparison per rig (bench_compensation)
        lines += ["", *_rig_tables(result.pop("rigs"))]
    # one table per top-level key of the result (a run, a rate, the goals), in the script's order
    groups: dict[str, list[tuple[str, Any]]] = {}
    # the per-case rows stay in the JSON file (the page names it); the tables give the figures
    for k, v in _flatten(result):
        head, _, rest = k.partition(".")
        groups.setdefault(head if rest else "", []).append((rest or k, v))
    for head, rows in groups.items():
        lines += ["", f"**{head}**" if head else "", "", "| figure | value |", "|---|---|"]
        lines += [f"| `{k}` | {_cell(_fmt(v))} |" for k, v in rows]
    return "\n".join(lines) + "\n"


def _rig_tables(rigs: dict[str, Any]) -> list[str]:
    """Markdown lines: RMS [nm] of each case on each rig, on the trajectory recorded or learnt (A)
    and a new one (B), with the noise floor; then each rig's ratios beside its goal."""
    cases: list[str] = []
    for r in rigs.values():
        cases += [c for c in r.get("table", {}) if c not in cases]
    out = [
        "**RMS error [nm], A / B** (A: the trajectory recorded or learnt, B: a new one)",
        "",
        "| rig | floor | " + " | ".join(cases) + " |",
        "|---|---|" + "---|" * len(cases),
    ]
    for name, r in rigs.items():
        cells = []
        for c in cases:
            v = r.get("table", {}).get(c) or {}
            ab = [f"{v[k]['rms_m'] * 1e9:.2f}" if k in v else "-" for k in ("A", "B")]
            cells.append(" / ".join(ab) if v else "-")
        floor = r.get("noise_floor_m")
        out.append(f"| {name} | {_fmt(floor * 1e9) if floor else '-'} | " + " | ".join(cells) + " |")
    keys: list[str] = []
    for r in rigs.values():
        keys += [k for k in r.get("ratios", {}) if k not in keys]
    out += ["", "**Ratios**", "", "| rig | goal | " + " | ".join(f"`{k}`" for k in keys) + " |"]
    out.append("|---|---|" + "---|" * len(keys))
    for name, r in rigs.items():
        ratios = r.get("ratios", {})
        out.append(
            f"| {name} | {_fmt(r.get('goal_ratio'))} | "
            + " | ".join(_fmt(ratios.get(k)) for k in keys)
            + " |"
        )
    diagnoses = [
        (name, label, info)
        for name, r in rigs.items()
        for label, info in (
            ("Procedure 2's run on A", r.get("augmented")),
            ("the identification run", (r.get("augmented") or {}).get("identification")),
        )
        if isinstance(info, dict) and "effects_found" in info
    ]
    if diagnoses:  # what each diagnosis found, said of its report data, and whether its model ran
        out += [
            "",
            "**Diagnoses** (the model that ran: `augmented`, or the nominal where the diagnosis "
            "did worse on its report data)",
            "",
            "| rig | diagnosis of | effects found | transfers | report shrink | ran |",
            "|---|---|---|---|---|---|",
        ]
        for name, label, info in diagnoses:
            found = ", ".join(info.get("effects_found") or []) or "none"
            ran = str(info.get("ran", "-")).split(" (")[0]
            shrink = info.get("report_shrink")
            out.append(
                f"| {name} | {label} | {found} | {_fmt(info.get('transfers'))} | "
                f"{_fmt(shrink) if shrink is not None else '-'} | {ran} |"
            )
    return out


# --------------------------------------------------------------------------- the mkdocs event


def render(markdown: str) -> str:
    """Replace every ``<!-- hil:... -->`` mark of a page by its generated part."""

    def part(m: re.Match[str]) -> str:
        kind, arg = m.group(1), m.group(2)
        if kind == "cli":
            return cli_reference()
        if kind == "stops":
            return stops()
        if kind == "effects":
            return effects()
        if kind == "api":
            return api()
        if kind == "bench" and arg:
            return bench(arg)
        raise ValueError(f"unknown generated part {m.group(0)!r}")

    return _MARK.sub(part, markdown)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """mkdocs: generate the marked parts of each page."""
    return render(markdown)
