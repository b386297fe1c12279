"""The README's Python examples run as printed."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", README.read_text(encoding="utf-8"), flags=re.M | re.S)


def test_the_readme_has_python_examples():
    assert _python_blocks()


@pytest.mark.parametrize("k", range(len(_python_blocks())))
def test_readme_python_example_runs(k, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the examples write files (model.save) where they run
    namespace: dict = {"__name__": "readme"}
    exec(compile(_python_blocks()[k], f"README.md python block {k + 1}", "exec"), namespace)
    if "model" in namespace:  # the library example: what it saved loads back the same
        from dbnlab import DBN

        model, loaded = namespace["model"], DBN.load(tmp_path / "toy.dbn")
        assert loaded.variables == model.variables
        for name in model.transition:
            assert (loaded.transition[name] == model.transition[name]).all()


def _cli_lines() -> list[str]:
    """The commands of the README's ``sh`` blocks that call ``dbnlab``, continuations joined and
    trailing comments dropped."""
    lines = []
    for block in re.findall(r"^```sh\n(.*?)^```", README.read_text(encoding="utf-8"), flags=re.M | re.S):
        joined = re.sub(r"\\\s*(#[^\n]*)?\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("dbnlab "):
                lines.append(line)
    return lines


def test_the_readme_lists_every_command():
    from dbnlab.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    listed = {line.split()[1] for line in _cli_lines()}
    assert set(sub.choices) <= listed, sorted(set(sub.choices) - listed)


@pytest.mark.parametrize("line", _cli_lines())
def test_readme_command_line_parses(line):
    import shlex

    from dbnlab.cli import build_parser

    args = build_parser().parse_args(shlex.split(line)[1:])  # exits (SystemExit) on a bad flag
    assert args.command == line.split()[1]


def test_every_commands_help_shows_the_defaults():
    """``dbnlab <command> --help`` ends an option's help with the value it takes when not given
    (0 and -1 included); options without a default (required ones, flags) show none."""
    from dbnlab.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():
        text = " ".join(parser.format_help().split())
        for action in parser._actions:
            if not action.option_strings or action.help == "show this help message and exit":
                continue
            shown = f"(default: {action.default})" in text
            if action.default is None or action.default is False or action.required:
                assert not shown or "default" in (action.help or ""), (name, action.dest)
            else:
                assert shown or "default" in (action.help or ""), (name, action.dest, action.default)
    assert "--seed SEED the runs' seed (the same seed, the same logs) (default: 0)" in " ".join(
        sub.choices["simulate"].format_help().split())


def _anchor(heading: str) -> str:
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to ``-``."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", path.read_text(encoding="utf-8"), flags=re.M | re.S)
    return {_anchor(h) for h in re.findall(r"^#{1,6} (.+)$", text, flags=re.M)}


def test_anchor_follows_github():
    assert _anchor("Table 1: one-step prediction") == "table-1-one-step-prediction"
    assert _anchor("Monte Carlo noise, and the mission status in expectation") == (
        "monte-carlo-noise-and-the-mission-status-in-expectation")


@pytest.mark.parametrize("doc", [README, *sorted((README.parent / "docs").glob("*.md"))],
                         ids=lambda p: p.name)
def test_relative_links_resolve(doc):
    """Every relative link of the README and of docs/*.md names a file of the repository, and
    its #anchor, if any, a heading of that file."""
    text = re.sub(r"^```.*?^```", "", doc.read_text(encoding="utf-8"), flags=re.M | re.S)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue  # http:, https:, mailto:
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        if not path.exists() or (anchor and path.suffix == ".md" and anchor not in _anchors(path)):
            broken.append(target)
    assert not broken, f"{doc.name}: broken link(s) {broken}"
