"""Domain exceptions of smcgen.

Each subclasses a built-in so that callers may catch either.  Messages say
what was expected, what was found and, where it helps, how to fix it.
The CLI maps them to exit codes (CONTRACT.md section 4).
"""

from __future__ import annotations


class SmcgenError(Exception):
    """Base class of every error smcgen raises on purpose."""

    exit_code = 2


class SpecError(SmcgenError, ValueError):
    """The spec file is invalid (CONTRACT.md section 1); exit status 2."""

    exit_code = 2


class VerificationError(SmcgenError, AssertionError):
    """A design assumption or a derivation check failed; exit status 1."""

    exit_code = 1


class CodegenError(SmcgenError, RuntimeError):
    """Code generation, compilation or loading of artifacts failed."""

    exit_code = 2


class CompilerNotFound(CodegenError):
    """No usable C compiler (``$CC`` or ``cc``); the runtime falls back to CasADi's VM."""


class SimulationError(SmcgenError, RuntimeError):
    """A simulation failed numerically (NaN, Inf or a state bound); exit 3."""

    exit_code = 3


class SmcgenIOError(SmcgenError, OSError):
    """An I/O or environment failure (an output that cannot be written, an unreadable input); exit 4.

    The message names the path or command.
    """

    exit_code = 4


class SmcgenWarning(UserWarning):
    """A result was produced, but under a condition the user must know (forced design, VM fallback)."""
