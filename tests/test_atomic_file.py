"""Files replaced whole or not at all."""

from __future__ import annotations

import json

import pytest

from dcur_ros.atomic_file import replacing, write_json


def test_a_rewrite_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "status.json"
    write_json(path, {"state": "running"})
    write_json(path, {"state": "done"}, indent=2)
    assert json.loads(path.read_text()) == {"state": "done"}
    assert [p.name for p in tmp_path.iterdir()] == ["status.json"]


@pytest.mark.parametrize("durable", [False, True])
def test_a_write_that_fails_midway_leaves_the_old_file_readable(tmp_path, durable):
    path = tmp_path / "cohort.json"
    write_json(path, {"members": [1, 2]})
    text = json.dumps({"members": [1, 2, 3]}).encode()
    with pytest.raises(OSError), replacing(path, durable=durable) as handle:
        handle.write(text[: len(text) // 2])
        raise OSError("disk full")
    assert json.loads(path.read_text()) == {"members": [1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["cohort.json"]
