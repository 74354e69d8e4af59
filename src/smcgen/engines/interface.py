"""The one interface of smcgen's engines (issue 21 item 4): what a plan of :func:`smcgen.simulate` calls.

The loop engine (:class:`smcgen.engines.simulator._LoopRun`), the fused engine's C loop (the ``run`` of
:func:`smcgen.engines.simulator._native`) and its CasADi chunks on the VM
(:meth:`smcgen.engines.fused.FusedHorizon.run`) are each an :class:`EngineRun`: the same inputs, the same
``(X, LOG, failed)``, bit for bit (tests/test_fused.py). ``mypy`` checks every engine against it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

__all__ = ["EngineRun", "RunInputs", "RunOutput"]

#: ``X`` (N + 1, n) with ``X[0] = x0``; ``LOG`` (N, nlog) in the manifest's log layout
#: (:func:`smcgen.engines.steps.log_fields`); ``failed``: the first sample whose log is not finite or whose next
#: state leaves the bound, else None
RunOutput = tuple[np.ndarray, np.ndarray, int | None]


@dataclass(frozen=True, eq=False)
class RunInputs:
    """One horizon of N = len(NZ) samples of a resolved run, as every engine takes it.

    ``x0``, ``xc0``, ``p``: the plant's and the controller's initial states and the parameter vector the gate
    packed; ``W3``: the disturbance at t_k, t_k + dt/2, t_k + dt, (N, 3 m) (None where the engine computes w
    itself, the fused C loop); ``NZ``: the measurement noise, (N, n); ``dt``: the sample time; ``bound``: the
    state bound; ``extras``: the step's inputs after dt in the order of
    :meth:`smcgen.engines.steps.Structure.extra_inputs` ((N, size) per sample, or (size,) constant).
    """

    x0: np.ndarray
    xc0: np.ndarray
    p: np.ndarray
    W3: Any
    NZ: np.ndarray
    dt: float
    bound: float
    extras: Sequence[np.ndarray] = ()

    @property
    def N(self) -> int:
        """The number of samples."""
        return len(self.NZ)


class EngineRun(Protocol):
    """An engine's run of one plan: :class:`RunInputs` in, :data:`RunOutput` out."""

    def __call__(self, inputs: RunInputs) -> RunOutput: ...
