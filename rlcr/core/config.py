"""One way to configure rlcr: settings are frozen dataclasses with attribute docstrings, and this is the error
every setting that cannot be used raises, worded for the user (the file and the key where there is one)."""

from __future__ import annotations

from rlcr.core.errors import RlcrError


class ConfigError(ValueError, RlcrError):
    """A setting that cannot be used: an unknown key, a wrong type, a value out of range."""
