"""User-facing errors.

Every exception that a user can cause by what they typed (a bad env id, a nonsense hyperparameter, a
checkpoint that does not fit) derives from :class:`UserError`. The CLI prints these as one line and exits
non-zero without a traceback; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import errno
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def yaml_problem(exc: Exception) -> str:
    """A YAML parser's error as one line, for a message: what is wrong and where ('expected the node content,
    but found '<stream end>' at line 2, column 1'); PyYAML's own text spans several lines."""
    problem, mark = getattr(exc, "problem", None), getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return "; ".join(lines[:2]) or type(exc).__name__


class UserError(Exception):
    """Base class for errors caused by user input rather than by a bug."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are a :class:`UserError`: one line and exit status 2, like the other
    errors of the command line."""

    def error(self, message: str):
        raise UserError(f"{self.prog}: {message}")


class ConfigError(UserError):
    """A hyperparameter or option is out of its valid range."""


class EnvironmentSpecError(UserError):
    """The environment id is unknown, or its spaces are not supported."""


class ObservationError(UserError, ValueError):
    """An observation handed to an agent (``predict``) does not fit it: another shape, or not finite."""


class CheckpointError(UserError):
    """A checkpoint is missing, corrupt, or does not fit the agent it is loaded into."""


class RunDirectoryError(UserError):
    """The output directory holds a different run, or no run where one is expected."""


class CorruptCheckpointError(CheckpointError):
    """A checkpoint file is missing, truncated, or its bytes differ from its SHA-256 digest: the run directory
    falls back to an older checkpoint (unlike a checkpoint of another agent or version, which is an error)."""


class StorageError(UserError, OSError):
    """A file could not be written (disk full, read-only file system, no permission). The message names the
    file and the cause; the file's previous version, if any, is kept."""


class RunFormatError(RunDirectoryError, ValueError):
    """A file of a run directory does not have the format its reader expects (malformed, or written by a
    newer version)."""


class SchemaError(ValueError):
    """A row logged to a run directory carries a column outside its file's schema (a bug in the caller)."""


class NonFiniteLossError(RuntimeError):
    """A loss became NaN or infinite; training stops and keeps the last good checkpoint."""


class EnvironmentFaultError(UserError):
    """The environment misbehaved while training ran: a NaN or infinite observation or reward, an observation
    of the wrong shape, or an exception inside ``reset`` or ``step``. The message names the episode and step;
    the last good checkpoint is kept."""


class NonFiniteStateError(NonFiniteLossError):
    """A value about to be stored (a transition entering the buffer, parameters entering a checkpoint) is NaN
    or infinite; nothing non-finite is saved."""


def describe_os_error(exc: OSError) -> str:
    """The cause of ``exc`` in words with its errno name, e.g. 'No space left on device (ENOSPC)'."""
    if exc.errno in errno.errorcode:
        return f"{os.strerror(exc.errno)} ({errno.errorcode[exc.errno]})"
    return str(exc) or type(exc).__name__


@contextmanager
def writing(path: str | Path, consequence: str = "") -> Iterator[None]:
    """Turn an :class:`OSError` raised while writing ``path`` into a one-line :class:`StorageError` naming the
    path, the cause and (``consequence``) what was kept."""
    try:
        yield
    except StorageError:
        raise
    except OSError as exc:
        error = StorageError(f"cannot write {path}: {describe_os_error(exc)}{consequence}")
        error.errno = exc.errno
        raise error from exc
