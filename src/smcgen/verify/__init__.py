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
# The names are re-exported (``X as X``) for tests and the audit.
from .base import (
    CHECKS as CHECKS,
    EXACT_MATCH_TOL as EXACT_MATCH_TOL,
    N_SAMPLES as N_SAMPLES,
    RESIDUAL_TOL as RESIDUAL_TOL,
    SAMPLE_TOL as SAMPLE_TOL,
    SEED as SEED,
    KINDS as KINDS,
    KIND_OF as KIND_OF,
    STATUSES as STATUSES,
    Check as Check,
    Targets as Targets,
    acl_exact as acl_exact,
    check as check,
    disturbance_bound as disturbance_bound,
    exact_P as exact_P,
    format_table as format_table,
    identity_residual as identity_residual,
    numeric_values as numeric_values,
    run_checks as run_checks,
    summary_line as summary_line,
    targets as targets,
)
from .assumptions import (
    assumption_1_controllable as assumption_1_controllable,
    closed_loop_hurwitz as closed_loop_hurwitz,
    p_solves_3 as p_solves_3,
    q_positive_definite as q_positive_definite,
    regular_form_1_2 as regular_form_1_2,
)
from .sliding import (
    decay_11 as decay_11,
    lyapunov_derivative_10 as lyapunov_derivative_10,
    paper_9_as_printed as paper_9_as_printed,
    phi_5_6 as phi_5_6,
    phi_text_3_1 as phi_text_3_1,
    sliding_dynamics_7_8 as sliding_dynamics_7_8,
)
from .reaching import (
    adaptive_identity as adaptive_identity,
    reaching_16 as reaching_16,
    sigma_dot_13_14 as sigma_dot_13_14,
    sigma_dot_21 as sigma_dot_21,
    sigma_dot_29 as sigma_dot_29,
    sigma_dot_residual as sigma_dot_residual,
    switch_rule_22 as switch_rule_22,
    terminal_manifold_12 as terminal_manifold_12,
)
from .lyapunov_steps import lyapunov_v3_25_28 as lyapunov_v3_25_28, lyapunov_v4_30_33 as lyapunov_v4_30_33
from .discrete import (
    barrier_fixed_point as barrier_fixed_point,
    quasi_sliding_band as quasi_sliding_band,
    reaching_time_17_20 as reaching_time_17_20,
    s_on_manifold as s_on_manifold,
)
from .closed_loop import CLOSED_LOOP_CHECKS as CLOSED_LOOP_CHECKS
from .implicit import implicit_inclusion_5_11 as implicit_inclusion_5_11
from .input_gain import input_gain_rcond_5_4 as input_gain_rcond_5_4
from .normal_form import (
    normal_form_5_10 as normal_form_5_10,
    normal_form_region_5_10 as normal_form_region_5_10,
    observer_differentiator_5_10 as observer_differentiator_5_10,
)
from .premises import fixed_gain_premise_13 as fixed_gain_premise_13
from .updates import state_updates as state_updates
from .tracking import tracking_error_coordinates_5_2 as tracking_error_coordinates_5_2
from .override import gate_override_3 as gate_override_3
from .artifacts import (
    IDENTITIES as IDENTITIES,
    gates_generation as gates_generation,
    artifact_checks as artifact_checks,
    code_checks as code_checks,
    memory_artifacts as memory_artifacts,
)
# isort: on

#: the super-twisting law's closed loop (CONTRACT.md 5.1), declared by smcgen.laws.super_twisting
super_twisting_5_1 = CLOSED_LOOP_CHECKS["super_twisting_5_1"]

__all__ = [
    "CHECKS",
    "CLOSED_LOOP_CHECKS",
    "IDENTITIES",
    "KINDS",
    "KIND_OF",
    "STATUSES",
    "Check",
    "Targets",
    "acl_exact",
    "artifact_checks",
    "barrier_fixed_point",
    "check",
    "code_checks",
    "disturbance_bound",
    "exact_P",
    "format_table",
    "gates_generation",
    "identity_residual",
    "memory_artifacts",
    "numeric_values",
    "run_checks",
    "s_on_manifold",
    "sigma_dot_residual",
    "summary_line",
    "targets",
]
