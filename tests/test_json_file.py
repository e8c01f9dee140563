"""Run files written whole or not at all."""

from __future__ import annotations

import json

import pytest

from dcur_ros.results import json_file
from dcur_ros.results.json_file import write_json


def test_a_rewrite_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "status.json"
    write_json(path, {"state": "running"})
    write_json(path, {"state": "done"}, indent=2)
    assert json.loads(path.read_text()) == {"state": "done"}
    assert [p.name for p in tmp_path.iterdir()] == ["status.json"]


def test_a_write_that_fails_midway_leaves_the_old_file_readable(tmp_path, monkeypatch):
    path = tmp_path / "cohort.json"
    write_json(path, {"members": [1, 2]})

    def write_half_then_fail(self, text):
        with open(self, "w") as file:
            file.write(text[: len(text) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(json_file.Path, "write_text", write_half_then_fail)
    with pytest.raises(OSError):
        write_json(path, {"members": [1, 2, 3]})
    assert json.loads(path.read_text()) == {"members": [1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["cohort.json"]
