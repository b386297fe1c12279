"""Small worlds for the navigation tests."""

from __future__ import annotations

import json

import pytest


def corridor_doc(**over):
    """An 8 m x 3 m corridor, start at x = 1, goal at x = 6, no people."""
    doc = {
        "format": "dbnlab-map/1",
        "name": "tiny",
        "bounds": [0, 0, 8, 3],
        "walls": [[0, 0, 8, 0], [8, 0, 8, 3], [8, 3, 0, 3], [0, 3, 0, 0]],
        "obstacles": [{"circle": [3.5, 2.2, 0.3]}],
        "people": [],
        "start": [1.0, 1.5, 0.0],
        "goal": [6.0, 1.5],
        "time_limit_s": 40,
        "zones": [{"type": "corridor", "box": [0, 0, 8, 3]}],
    }
    doc.update(over)
    return doc


@pytest.fixture(name="corridor_doc")
def corridor_doc_fixture():
    """The builder of corridor map documents (keyword overrides)."""
    return corridor_doc


@pytest.fixture
def tiny_map(tmp_path):
    path = tmp_path / "maps" / "tiny.json"
    path.parent.mkdir()
    path.write_text(json.dumps(corridor_doc()))
    return path
