"""The documentation: the generated command-line reference covers the whole parser, the README
stays two screens with the two Quick start commands, and what the site promises is there.

The site itself is built by ``.ci/run`` (``mkdocs build --strict``); these tests need no mkdocs.
"""

import argparse
import dataclasses
import importlib.util
import json
import re
from pathlib import Path

import pytest

from hil.cli import build_parser

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
README = REPO / "README.md"
INSTALL_DEMO = "python3.11 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/hil demo"
INSTALL_TEST = (
    "python3.11 -m venv .venv && .venv/bin/pip install -e '.[test]' && .venv/bin/python -m pytest -q -n 2"
)


def _hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _every_command(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """The parser and every subparser below it (walked here, not by the generator under test)."""
    out = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out += _every_command(sub)
    return out


def _sections(markdown: str) -> dict[str, str]:
    """The reference's sections by command (``## `hil run` ...``)."""
    parts = re.split(r"^## `([^`]+)`.*$", markdown, flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def _missing(parser: argparse.ArgumentParser, markdown: str) -> list[str]:
    sections = _sections(markdown)
    missing = []
    for p in _every_command(parser):
        text = sections.get(p.prog)
        if text is None:
            missing.append(p.prog)
            continue
        for action in p._actions:
            if action.help == argparse.SUPPRESS:  # hidden on purpose, as in --help
                continue
            names = action.option_strings or [action.metavar or action.dest]
            for name in names:
                if isinstance(name, tuple):
                    name = name[0]
                if not re.search(rf"(?<![\w-]){re.escape(str(name))}(?![\w-])", text):
                    missing.append(f"{p.prog} {name}")
    return missing


def test_the_cli_reference_covers_every_subcommand_and_option():
    parser = build_parser()
    assert len(_every_command(parser)) > 5
    assert _missing(parser, _hooks().cli_reference(parser)) == []


def test_the_cli_reference_check_fails_when_a_command_or_an_option_is_left_out():
    """The check above can fail: a reference without one command's section, or with one option's
    line removed, is caught."""
    parser = build_parser()
    full = _hooks().cli_reference(parser)
    no_tune = re.sub(r"^## `hil tune`.*?(?=^## `)", "", full, flags=re.M | re.S)
    assert "hil tune" in _missing(parser, no_tune)
    no_option = "\n".join(ln for ln in full.splitlines() if "--stale-ticks" not in ln)
    assert "hil run --stale-ticks" in _missing(parser, no_option)


def test_a_new_option_appears_in_the_reference_without_editing_the_docs():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sub.choices["run"].add_argument("--brand-new-option", help="added by another engineer")
    assert "--brand-new-option" in _sections(_hooks().cli_reference(parser))["hil run"]


def test_readme_is_two_screens_with_the_two_quick_start_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", quick, re.S).group(1).strip().splitlines()
    assert block == [INSTALL_DEMO, INSTALL_TEST]


def test_readme_test_command_is_what_ci_runs():
    ci = (REPO / ".ci" / "run").read_text()
    assert ".venv/bin/python -m pytest -q -n 2\n" in ci
    assert re.search(r"pip install -q -e '\.\[test[,\]]", ci)


def test_the_front_page_reaches_what_newcomers_look_for():
    """Trajectory time rules, .mat layouts, the start-state note, stop names and exit codes: one
    link from the front page, to a heading that exists."""
    index = (DOCS / "index.md").read_text()
    for page, anchor, heading in (
        ("files.md", "trajectory-files", "## Trajectory files"),
        ("files.md", "mat", "{ #mat }"),
        ("diagnosis.md", "start-state", "{ #start-state }"),
    ):
        assert f"({page}#{anchor})" in index
        assert heading in (DOCS / page).read_text()
    assert "(stops.md)" in index and "## Exit codes" in (DOCS / "stops.md").read_text()


def test_every_stop_of_the_loop_is_described():
    """A new stop in hil.errors must be described on the stops page (the generated list names it,
    but says only its docstring)."""
    from hil import errors

    text = (DOCS / "stops.md").read_text()
    stops = [
        c.__name__ for c in vars(errors).values() if isinstance(c, type) and issubclass(c, errors.LoopError)
    ]
    described = {n for n in stops if f"`{n}`" in text} | {"LoopError", "Interrupted"}
    assert set(stops) - described == set()
    assert "`interrupted: SIGINT`" in text


def test_every_field_of_the_diagnosis_json_is_documented():
    from hil.diagnose.result import Diagnosis

    text = (DOCS / "diagnosis.md").read_text()
    fields = [f.name for f in dataclasses.fields(Diagnosis) if f.name not in ("model", "arrays")]
    assert [f for f in fields if f"`{f}`" not in text] == []


def test_benchmark_tables_render_from_json_and_a_missing_file_is_a_note(tmp_path, monkeypatch):
    hooks = _hooks()
    for path in sorted((DOCS / "benchmarks").glob("*.json")):
        doc = json.loads(path.read_text())
        table = hooks.bench(path.stem)
        assert doc["command"] in table and "| figure | value |" in table
    monkeypatch.setattr(hooks, "BENCH", tmp_path)
    (tmp_path / "b.json").write_text(
        json.dumps({"command": "python b.py --json", "result": {"x": {"y": 1.5}}})
    )
    assert "**x**" in hooks.bench("b") and "| `y` | 1.5 |" in hooks.bench("b")
    note = hooks.bench("bench_nothing")
    assert "record.py scripts/bench_nothing.py" in note


def test_a_comparison_per_rig_renders_as_a_table_of_rigs_and_cases(tmp_path, monkeypatch):
    hooks = _hooks()
    monkeypatch.setattr(hooks, "BENCH", tmp_path)
    rig = {
        "noise_floor_m": 1e-9,
        "table": {
            "feedback": {"A": {"rms_m": 2.1e-7}, "B": {"rms_m": 2.8e-7}},
            "ilc": {"A": {"rms_m": 1.08e-9}},
        },
        "ratios": {"ilc_B_over_A": 6.1},
        "goal_ratio": 0.5,
        "augmented": {
            "effects_found": ["creep", "weights"],
            "transfers": True,
            "report_shrink": 0.98,
            "ran": "augmented",
            "identification": {
                "effects_found": ["thresholds", "drift"],
                "transfers": False,
                "report_shrink": -34.5,
                "ran": "nominal (the diagnosis's model did worse on its report data)",
            },
        },
    }
    doc = {"command": "python c.py --json", "result": {"rigs": {"creep": rig}, "step": {"step_us_best": 5.3}}}
    (tmp_path / "c.json").write_text(json.dumps(doc))
    text = hooks.bench("c")
    assert "| rig | floor | feedback | ilc |" in text
    assert "| creep | 1 | 210.00 / 280.00 | 1.08 / - |" in text
    assert "| creep | 0.5 | 6.1 |" in text
    assert "| `step_us_best` | 5.3 |" in text  # the rest as figures
    assert "| creep | Procedure 2's run on A | creep, weights | yes | 0.98 | augmented |" in text
    assert "| creep | the identification run | thresholds, drift | no | -34.5 | nominal |" in text


def test_an_unknown_generated_part_fails_the_build():
    with pytest.raises(ValueError, match="unknown generated part"):
        _hooks().render("<!-- hil:nothing -->\n")


def test_the_effects_table_is_generated_from_the_effects_themselves():
    from hil.effects import EFFECTS

    text = _hooks().render("<!-- hil:effects -->\n")
    for name, cls in EFFECTS.items():
        (row,) = [r for r in text.splitlines() if r.startswith(f"| `{name}` |")]
        assert all(f"`{k}`" in row.split("|")[2] for k in cls.required), row
    assert "| `dynamics` | `f_n`, `zeta` | `tau` (0) |" in text
