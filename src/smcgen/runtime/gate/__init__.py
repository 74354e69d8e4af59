"""Every number of a run goes through one gate: spec values plus overrides -> a checked parameter vector.

:func:`resolve` is what ``simulate``, the engines, sweeps, ``export`` and ``tune`` call; it is
the only place a parameter vector ``p`` is packed.  Given the artifacts' manifest (which
records the spec's TOML content), a law, a scenario and overrides (``--set``), it

1. applies the overrides to a copy of the spec's content (keys as in CONTRACT.md 5.6:
   controller keys ``mu``, ``F``, ``reference.G``, ``super_twisting.k1``; plant parameters as
   ``plant.<name>`` or the bare name where no controller key has it; scenario keys as
   ``scenario.dt``, ``scenario.x0``, ``scenario.noise.power``, ...), refusing structural keys
   (``exponent``, ``law``, expressions) with a message saying to edit the spec;
2. validates the result with the spec's own rules (:mod:`smcgen.core.rules`: the same
   :class:`~smcgen.core.errors.SpecError` messages, exit 2);
3. re-runs the design with the new numbers: A11, A12 and B from the generated
   ``<name>_blocks`` function, P from (3) by :func:`smcgen.core.lyapunov.solve_3` (``control.lyap``, the
   design's solver: a spec and an override with the same numbers give the same bits) where an override
   moves A11, A12, F or Q, else the design's own P from the manifest (what solving again gives, bit for
   bit; no python-control imported), and the design checks numerically:
   Assumption 1, A11 - A12 F Hurwitz, Q symmetric positive definite, P positive definite and
   solving (3).  A failed check is a :class:`~smcgen.core.errors.VerificationError` (exit 1) unless
   ``force``; a forced run records the failed checks (``Resolved.forced``, summary.json);
4. packs ``p`` in the manifest's layout and the law's initial controller state.

P is always derived here (from Q, or given by the spec): it cannot be overridden where the
spec gives Q, and F cannot be overridden where the spec gives P (the pair would no longer
satisfy (3)).  NumPy only, and python-control where P must be solved anew; never SymPy. The rule of the
spec that needs the symbolic plant (an expression real and finite with new parameter values) is checked
numerically at x0 here; the command line checks only the keys of ``--set`` before a generation, the numbers
once, here (docs/gate.md).
"""

from __future__ import annotations

from ...core.numeric import RCOND_MIN, rcond_1, reference_residual, singular_input_gain
from .checks import DesignCheck, design_checks, reference_grid
from .overrides import SCENARIO_OVERRIDES, STRUCTURAL, apply_overrides, parse_set
from .packing import GUARD_CODES, SWITCHING_CODES
from .resolver import Resolved, resolve

__all__ = [
    "GUARD_CODES",
    "RCOND_MIN",
    "SCENARIO_OVERRIDES",
    "STRUCTURAL",
    "SWITCHING_CODES",
    "DesignCheck",
    "Resolved",
    "apply_overrides",
    "design_checks",
    "parse_set",
    "rcond_1",
    "reference_grid",
    "reference_residual",
    "resolve",
    "singular_input_gain",
]
