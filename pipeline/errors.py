"""Refusals a user can cause, and the exit codes the CLI gives them.

The lowest module of the package: it imports nothing of drumflow, so every layer can raise these
without importing a layer above it.
"""
from __future__ import annotations

EXIT_BAD_INPUT = 2   # a refusal: one line on stderr, nothing computed or written
EXIT_INTERRUPTED = 130


class DrumflowError(Exception):
    """A refusal the CLI prints on one line (exit code EXIT_BAD_INPUT)."""


class UsageError(DrumflowError):
    """A refusal that is not about one spec key (a missing dataset, an unknown figure)."""


class SpecError(DrumflowError, ValueError):
    """A spec that cannot run: `path` names the file, `key` the dotted key, `constraint` what must hold."""

    def __init__(self, path, key: str, constraint: str):
        self.path, self.key, self.constraint = str(path), key, constraint
        super().__init__(f"{self.path}: {key}: {constraint}")


class ParameterError(ValueError):
    """An impossible model parameter: `key` names it, `constraint` says what must hold."""

    def __init__(self, key: str, constraint: str):
        super().__init__(f"{key}: {constraint}")
        self.key = key
        self.constraint = constraint
