"""User-facing errors: each carries a one-line message naming the offending key, file or value and why.

The CLI turns every ``TestbedError`` into that line on stderr and exit code 2, without a traceback.
Library users catch them like any ``ValueError`` (``ConfigError``) or ``OSError``-like failure.
"""

from __future__ import annotations


class TestbedError(Exception):
    """Base class of errors that are the user's input, not a bug: the message is one line."""

    __test__ = False  # not a pytest test class, despite the name

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


class ConfigError(TestbedError, ValueError):
    """A configuration key, value or file is wrong (unknown key, wrong type, non-physical value, missing file)."""


class ModelFileError(TestbedError):
    """A TP model file is missing, corrupt, foreign or inconsistent with what it is used for."""


class IdentificationError(TestbedError):
    """Identification failed: no excitation, no convergence, or a model with no continuous-time equivalent."""


class RecordingError(TestbedError):
    """A Rerun recording is unreadable, truncated, not self-describing or of another layout version."""
