"""Verification checks of a design, each a named function with its equation number.

A check returns a :class:`Check`; :func:`run_checks` runs the registry in order.
The core (``Check``, the registry, shared helpers) is :mod:`smcgen.verify.base`; the checks
live in topic modules, imported below in the order of ``smcgen verify``'s table.
What each check proves, its equation and whether it is exact or numeric is
written down in ``docs/verification.md``.

Kinds of checks
---------------
* **Design assumptions** (``assumption=True``, CONTRACT.md section 1):
  Assumption 1, A11 - A12 F Hurwitz, Q > 0, P solving (3).  ``generate``
  refuses a design that fails one of them unless forced.
* **Identities** of the derivation, checked symbolically on the design's own
  expressions (the generated code is built from the same objects): a non-zero
  residual is a failure (``status="fail"``).
* **Inequalities** the paper claims, checked numerically on samples.  Where a
  step of the paper's proof is false for a correct design, that is a finding
  about the paper, not a defect of the design: the check passes with
  ``status="finding"`` and says where the step holds.  The preconditions of the
  theorem (mu > 0, ...) are checked on the design's numbers and fail if violated.
* **Discrete time**: the quasi-sliding band of the sampled controller against
  ``switch_fraction * epsilon`` and ``epsilon`` per scenario; ``status="warning"``
  where the switch of (22) is not guaranteed, a failure where the barrier phase
  cannot hold at the scenario's dt.
"""

from __future__ import annotations

# isort: off
# Importing a topic module registers its checks (@check appends to CHECKS), so the order of these
# imports is the order of `smcgen verify`'s table and of the manifest's "checks": do not sort them.
from .base import (CHECKS, EXACT_MATCH_TOL, N_SAMPLES, RESIDUAL_TOL, SAMPLE_TOL, SEED, STATUSES, Check,  # noqa: F401
                   acl_exact, check, disturbance_bound, exact_P, format_table, numeric_values, run_checks)
from .assumptions import (assumption_1_controllable, closed_loop_hurwitz, p_solves_3,  # noqa: F401
                          q_positive_definite, regular_form_1_2)
from .sliding import decay_11, lyapunov_derivative_10, paper_9_as_printed, phi_5_6, sliding_dynamics_7_8  # noqa: F401
from .reaching import (reaching_16, sigma_dot_13_14, sigma_dot_21, sigma_dot_29, sigma_dot_residual,  # noqa: F401
                       switch_rule_22, terminal_manifold_12)
from .lyapunov_steps import lyapunov_v3_25_28, lyapunov_v4_30_33  # noqa: F401
from .discrete import barrier_fixed_point, quasi_sliding_band, reaching_time_17_20, s_on_manifold  # noqa: F401
# isort: on

__all__ = [
    "CHECKS",
    "STATUSES",
    "Check",
    "acl_exact",
    "barrier_fixed_point",
    "check",
    "disturbance_bound",
    "exact_P",
    "format_table",
    "numeric_values",
    "run_checks",
    "s_on_manifold",
    "sigma_dot_residual",
]
