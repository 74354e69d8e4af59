"""``smcgen tune``: gains chosen by optimisation through the generated closed loop (CONTRACT.md 5.6, issue 16).

What is tuned, and how (docs/tune.md has the study on the paper plant):

* **Variables** are numbers of the design by their spec keys (``mu``, ``Gamma``, ``epsilon``, ``F``,
  ``gamma``, ``omega``, ``va0``, ``boundary_layer``, ``super_twisting.k1``, ...), each with optional
  bounds ``NAME=LO:HI`` (per entry for a vector or a matrix).  Every candidate is a set of
  overrides that goes through the gate (:mod:`smcgen.runtime.gate`: the spec's rules, the design checks,
  P re-solved from (3)).  The optimisers work on a reparametrisation that no candidate can leave
  the rules with: a positive (or non-negative) number by its logarithm, ``switch_fraction`` by its
  logit, and F, where m = 1 and n - m <= 2, through the coefficients of the characteristic
  polynomial of A11 - A12 F (affine in F for one input; all positive is Hurwitz for degree <= 2),
  by their logarithms.  Any other F is tuned entry by entry, and a candidate that fails a design
  check is an evaluation error for the solver (never simulated: refused by the gate, or NaN in the
  gradient method, where P > 0 from (3) is checked in the graph).
* **The objective** is an expression of the run metrics (:data:`METRICS`) in the spec's expression
  language (:func:`smcgen.model.expr.parse_expr`, a whitelist: nothing is evaluated as Python), where
  ``M_0`` is the baseline's value of metric M *on the same draw* (so the objective of every draw is
  normalised by its paired baseline run, and the default :data:`DEFAULT_OBJECTIVE` scores exactly 2
  at the baseline); ``tv`` is ``control_total_variation``; ``reach_time`` and ``switch_time`` are
  the run's t_final where null; ``final_error`` is the Euclidean norm of x_N.  It is averaged over
  the scenarios and, with ``samples``, over Monte Carlo draws (initial state, disturbance amplitude
  and frequency, noise seeds; :func:`smcgen.apps.sweep.monte_carlo_runs`, seed 0).
* **derivative-free** (the default): CMA-ES (a small NumPy implementation) in the box of the
  reparametrised variables, each generation's candidates evaluated in parallel batches through
  :func:`smcgen.apps.sweep.sweep` (local processes, or any executor: a Dask client too).  It tunes
  the controller as the spec has it (sgn included) and any objective (reach times too).
* **gradient**: IPOPT (shipped with CasADi) with the gradient from CasADi's automatic
  differentiation of the whole horizon: the serialized step of the manifest rolled with
  ``mapaccum``, the parameter vector built from the variables in the graph, P(F) solved from (3)
  in the graph (vec(P) from (I kron Acl^T + Acl^T kron I) vec(P) = -vec(Q)), the metrics and the
  objective.  sgn has no useful derivative (zero almost everywhere): where the spec uses sgn the
  problem is tuned with tanh(sigma / delta), delta = epsilon / 2 of the spec (the spec's
  ``boundary_layer`` where it already uses sat or tanh), tuned.toml carries that switching, and
  the sgn result of the tuned gains is reported beside it (``sign`` in tune.json).  The mode
  switch of (22) and the guard stay discrete: the gradient is that of the piecewise-smooth
  objective between switches.  Objectives with reach_time, switch_time or guard counts are
  refused (use derivative-free).
* **Output** (:func:`write_tune`): ``tuned.toml`` (the spec text with the tuned values, checked by
  re-reading it), ``tune.json`` (the schema of CONTRACT.md 5.6, plus a few keys documented in
  docs/tune.md), ``convergence.png``; and a held-out evaluation: the objective of baseline and
  tuned values on draws not used for tuning (seed ``samples``; with noise seeds the held-out seeds
  start after the tuning ones), normalised by the paired held-out baseline runs.

Nothing here prints but :func:`run_cli` (the command's report, as ``smcgen sweep``'s): progress goes through
tqdm, messages through ``logging`` (``smcgen.apps.tune``).
"""

from __future__ import annotations

from .ad import AdObjective, lyapunov_P
from .cli import run_cli
from .core import VERIFY_TRIES, TuneResult, tune, verify_overrides
from .objective import (
    ALIASES,
    DEFAULT_OBJECTIVE,
    METRICS,
    NOMINAL_KEYS,
    SMOOTH_METRICS,
    Objective,
    parse_objective,
    run_metrics,
    settle_rule,
)
from .problem import BAND_MARGIN, BAND_MARGIN_IPOPT, BOUNDARY_LAYER_FRACTION, METHODS, Problem
from .report import convergence_figure, write_tune
from .spec_text import tuned_name, tuned_spec_text
from .variables import (
    BOUND_FACTOR,
    DOMAINS,
    FRACTION_BOUNDS,
    INITIAL_STATE_KEYS,
    P_EXACT_TOLERANCE,
    SURFACE_KEYS,
    Variable,
    p_exact_error,
    parse_vary,
)

# the names of the former module smcgen/apps/tune.py (issue 21: split into this package, behaviour unchanged)
__all__ = [
    "ALIASES",
    "BAND_MARGIN",
    "BAND_MARGIN_IPOPT",
    "BOUNDARY_LAYER_FRACTION",
    "BOUND_FACTOR",
    "DEFAULT_OBJECTIVE",
    "DOMAINS",
    "FRACTION_BOUNDS",
    "INITIAL_STATE_KEYS",
    "METHODS",
    "METRICS",
    "NOMINAL_KEYS",
    "P_EXACT_TOLERANCE",
    "SMOOTH_METRICS",
    "SURFACE_KEYS",
    "VERIFY_TRIES",
    "AdObjective",
    "Objective",
    "Problem",
    "TuneResult",
    "Variable",
    "convergence_figure",
    "lyapunov_P",
    "p_exact_error",
    "parse_objective",
    "parse_vary",
    "run_cli",
    "run_metrics",
    "settle_rule",
    "tune",
    "tuned_name",
    "tuned_spec_text",
    "verify_overrides",
    "write_tune",
]
