"""The exceptions xpoint raises.

Every one derives from :class:`Error`, and ``str(e)`` is the message the ``xpoint`` command
line prints for the same failure (the file, the config key path, the valid choices). Each
also derives from the built-in exception a caller would expect, so ``except ValueError`` and
``except FileNotFoundError`` work too. Arguments of the wrong Python type raise ``TypeError``.
"""

from __future__ import annotations

__all__ = ["Error", "ConfigError", "InputError", "MissingFileError"]


class Error(Exception):
    """Base class of every error that the xpoint library reports."""


class ConfigError(Error, ValueError):
    """A config that does not parse or validate: an unknown key, an unknown component
    ``type``, a value of the wrong type or out of range."""


class InputError(Error, ValueError):
    """An image that cannot be used: a file that does not decode, or an array of an
    unsupported dtype or shape, empty, or holding NaN or infinite values."""


class MissingFileError(Error, FileNotFoundError):
    """An image, config or weights file that does not exist."""
