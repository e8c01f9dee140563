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
