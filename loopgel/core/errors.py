"""Exceptions with one clear message each, and the exit codes the command line maps them to."""

from __future__ import annotations

__all__ = ["LoopgelError", "ParameterError", "SceneError", "SettingError", "ChainRupture", "OutputError",
           "CheckpointError", "SolverError", "MemoryLimitError", "printable", "EXIT_BAD_INPUT", "EXIT_SOLVER_FAILED"]

EXIT_BAD_INPUT = 2
EXIT_SOLVER_FAILED = 3


class LoopgelError(Exception):
    """Base class: a problem with a single-line message meant for the user."""

    exit_code = 1


class ParameterError(LoopgelError, ValueError):
    """An impossible parameter (outside its physical range)."""

    exit_code = EXIT_BAD_INPUT


class SceneError(LoopgelError):
    """A malformed scene: ``file: key: problem``."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, path: str, key: str, problem: str) -> None:
        self.path, self.key, self.problem = str(path), key, problem
        super().__init__(f"{self.path}: {key}: {problem}")


class SettingError(LoopgelError, ValueError):
    """An impossible solver setting: ``key: problem`` (the scene layer adds the file)."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, key: str, problem: str) -> None:
        self.key, self.problem = key, problem
        super().__init__(f"{key}: {problem}")


class ChainRupture(LoopgelError, ArithmeticError):
    """A chain reached full extension, x = R/(N b) >= 1 (the pole of Linv)."""

    exit_code = EXIT_SOLVER_FAILED

    def __init__(self, x: float, where: str = "") -> None:
        self.x = x
        msg = f"chain rupture: relative chain extension x = {x:.6g} >= 1"
        super().__init__(msg + (f" ({where})" if where else ""))


class OutputError(LoopgelError):
    """A problem with an output folder or file: busy, foreign, not writable, full, or a
    checkpoint that cannot be resumed (exit code 2)."""

    exit_code = EXIT_BAD_INPUT


class CheckpointError(OutputError):
    """A state file that is unreadable, incomplete or does not fit the run resuming it."""


class SolverError(LoopgelError):
    """A solve that failed after all step cutting."""

    exit_code = EXIT_SOLVER_FAILED


class MemoryLimitError(LoopgelError):
    """A problem whose solver would need more memory than the machine has (estimated before
    the allocation): refused, not retried with smaller steps."""

    exit_code = EXIT_SOLVER_FAILED


def printable(text: object) -> str:
    """``text`` as it may be printed on a terminal: control characters (escape sequences,
    newlines, ...) escaped, so that a name from a file can neither break a message onto
    several lines nor drive the terminal."""
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in str(text))
