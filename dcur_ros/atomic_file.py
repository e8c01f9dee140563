"""Files replaced whole: a reader, or a kill at any moment, sees the old file or the new one."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO


@contextmanager
def replacing(path: Path | str, *, durable: bool = False) -> Iterator[BinaryIO]:
    """A binary handle on a sibling temporary file that is renamed over PATH when the block ends.

    A run's files are polled by other processes while it runs, and a run may be killed at any
    moment: `os.replace` makes the new file appear at once, so a reader never meets an empty
    or half-written one. If the block raises, the temporary file is removed and PATH is left
    as it was. `durable` also syncs the file and then its directory, so that the rename
    survives a power cut (checkpoints).
    """
    path = Path(path)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with temporary.open("wb") as handle:
            yield handle
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    if durable:
        _fsync_dir(path.parent)


def write_json(path: Path | str, document: Any, *, indent: int | None = None) -> Path:
    """Write `document` to PATH as JSON, whole or not at all (`replacing`)."""
    with replacing(path) as handle:
        handle.write((json.dumps(document, indent=indent) + "\n").encode())
    return Path(path)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
