"""The study's user-facing error, in a module that imports nothing: the run folders (:mod:`study.runs`), which the
analysis reads without the agents, raise it as the config does."""

from __future__ import annotations


class ConfigError(ValueError):
    """A config value or file that cannot be used; the message says what to change."""
