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
