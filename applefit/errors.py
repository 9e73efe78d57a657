"""Exception types raised by applefit.

Every error the library raises on purpose is an :class:`AppleFitError`, so callers
can catch one type. Bad arguments are also ``ValueError`` so that generic code
that expects the standard type keeps working.
"""

from __future__ import annotations


class AppleFitError(Exception):
    """Base class of every error raised by applefit."""


class InputError(AppleFitError, ValueError):
    """An argument has the wrong shape, dtype, range or size."""


class ModelError(AppleFitError):
    """A detection model is missing, corrupt, or of the wrong task."""


class BagError(AppleFitError):
    """A bag cannot be read, or lacks the topics the pipeline needs."""


class ConfigError(AppleFitError, ValueError):
    """A configuration file or parameter is invalid."""
