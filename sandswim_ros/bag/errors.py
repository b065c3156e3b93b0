"""Bag errors: each reaches the user as one clear line (they are :class:`UserError` subclasses)."""
from __future__ import annotations

from sandswim_core.errors import UserError


class BagError(UserError):
    """A bag file cannot be read or written as asked."""


class BagFormatError(BagError):
    """The file is not an MCAP bag at all (empty, garbage, wrong magic) or is corrupt."""


class BagTruncatedError(BagError):
    """The file is an MCAP bag whose writer stopped before closing it (no summary/footer).

    Its completed chunks can be recovered with ``sandswim bag repair``.
    """


class BagTopicError(BagError):
    """A topic the caller needs is not in the bag (or has the wrong type)."""
