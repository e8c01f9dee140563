"""ROS namespaces of runs: checked, or derived from the run directory so that runs never meet.

Over ROS every run lives in a namespace of its own. Unless the user names one, it is derived
from the run directory plus a short random suffix (`/dcur/<out dir name>_<6 hex digits>`),
so any number of runs on one machine and one ROS_DOMAIN_ID never see each other's topics or
services. The namespace is recorded in the run's config.json and printed at start.
"""

from __future__ import annotations

import re
import secrets
from pathlib import Path

from dcur_ros.errors import DcurError

NAMESPACE_ROOT = "/dcur"
"""Derived namespaces live under this one."""

_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_namespace(namespace: str) -> str:
    """`namespace` as an absolute ROS namespace; DcurError if it is not a valid one.

    A relative namespace ("lab/run3") is taken from the root ("/lab/run3"); "/" is the
    root namespace itself (every run there shares its names: isolation is then the user's).
    """
    text = namespace.strip()
    if text in ("", "/"):
        if text == "/":
            return "/"
        raise DcurError("the ROS namespace is empty")
    absolute = text if text.startswith("/") else f"/{text}"
    tokens = absolute[1:].rstrip("/").split("/")
    if absolute.endswith("/") or not all(_NAME_TOKEN.fullmatch(token) for token in tokens):
        raise DcurError(f"{namespace!r} is not a valid ROS namespace: use tokens of letters, digits "
                        "and underscores (not starting with a digit) separated by '/', e.g. /lab/run3")
    return absolute


def derived_namespace(out: Path) -> str:
    """A namespace of its own for the run in `out`: /dcur/<out dir name>_<6 random hex digits>."""
    name = re.sub(r"[^A-Za-z0-9_]+", "_", Path(out).resolve().name).strip("_") or "run"
    if name[0].isdigit():
        name = f"run_{name}"
    return f"{NAMESPACE_ROOT}/{name}_{secrets.token_hex(3)}"


def member_namespace(index: int) -> str:
    """Where member `index` of a cohort has its simulator: this name below the cohort's namespace."""
    return f"m{index}"


def run_token() -> str:
    """A new run's token: what its nodes' requests and replies carry, so that no other program's are used.

    Drawn anew each time a run's nodes are started (a resumed run gets another). It keeps out what
    does not know it; anything that reads the domain's traffic can learn it (docs/reliability.md).
    """
    return f"dcur-{secrets.token_hex(16)}"
