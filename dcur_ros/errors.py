"""Errors that the CLI turns into one-line messages and a non-zero exit."""


class DcurError(Exception):
    """Base class of every error that is the user's input or data, not a bug."""


class CurriculumError(DcurError, ValueError):
    """A curriculum string or value is invalid."""


class BagError(DcurError):
    """A bag is missing, unreadable, truncated, or holds the wrong data."""


class ContinuityError(DcurError):
    """Transition indices have a gap, a duplicate, or the wrong dimensions."""


class InvalidAction(DcurError, ValueError):
    """An action has the wrong length, is not finite, or is out of bounds."""


class NodeDied(DcurError):
    """A node (or the peer it talks to) stopped unexpectedly."""


def one_line(exc: BaseException, max_chars: int = 300) -> str:
    """`exc` as one line of an error message: its type and its text, white space folded, cut at `max_chars`.

    Libraries' exceptions (h5py, onnxruntime, rosbags, ray) span lines or pages; the first
    characters say what is wrong.
    """
    text = " ".join(str(exc).split())
    if len(text) > max_chars:
        text = text[: max_chars - 3].rstrip() + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
