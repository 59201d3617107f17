"""Named errors of the bag package; every message is one line a user can act on."""
from __future__ import annotations


class BagError(Exception):
    """A bag cannot be read, written or recovered; the message names the file and the reason."""


class BagNameError(BagError, ValueError):
    """A bag or split name would escape its output directory or is not a plain file name."""
