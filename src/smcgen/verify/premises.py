"""The premise of the fixed-gain law (13): the known bound v dominates the disturbance (issue 22).

(13) with vhat = v gives, on sigma, d(sigma)/dt = -(v + mu) sgn(sigma) + w (the matched disturbance
with unit gain, (2)); the reaching condition sigma^T d(sigma)/dt <= -mu |sigma| needs |w| <= v.
The check evaluates |w(t)| (Euclidean) of every scenario at the times the plant sees it, the sample
times t_k and the RK4 half steps (:func:`smcgen.verify.base.disturbance_bound`), and compares the
largest value with v.  It fails where the spec's law is "fixed" and a scenario exceeds v; where the
spec's law is another one (the fixed law is a baseline beside it) an exceeded premise is a warning.
"""

from __future__ import annotations

from ..derivation.design import Design
from ..laws import REGISTRY
from .base import Check, check, disturbance_bound


def _known_bound(law: str) -> bool:
    """The law runs on a known disturbance bound v (it declares the sampled-band analysis "bound": law fixed)."""
    return REGISTRY[law].quasi_sliding == "bound"


@check
def fixed_gain_premise_13(d: Design) -> Check:
    """(13): v >= max_k |w(t_k)| in every scenario (the known bound of the fixed-gain law)."""
    c = d.spec.controller
    name, eq = "fixed_gain_premise_13", "(13)"
    if not any(_known_bound(law) for law in d.law_names):
        return Check(name, eq, True, "law fixed is not derived for this spec", status="skipped", method="samples")
    v = float(c.v)
    bounds = {k: disturbance_bound(d, k) for k in d.spec.scenarios}
    over = {k: w for k, w in bounds.items() if not w <= v}
    parts = "; ".join(f"{k}: {w:.4g}" for k, w in bounds.items())
    if not over:
        return Check(name, eq, True, f"v = {v:.4g} >= max |w| on the samples of every scenario ({parts})",
                     method="samples")  # fmt: skip
    worst = max(over, key=lambda k: over[k])
    detail = (
        f"v = {v:.4g} < max |w| = {over[worst]:.4g} in scenario {worst} ({len(over)} of {len(bounds)} scenarios "
        f"exceed it; {parts}): the fixed law (13) does not dominate the disturbance there"
    )
    if _known_bound(c.law):
        return Check(name, eq, False, detail + "; raise v to the bound", method="samples")
    return Check(name, eq, True, detail + f" (law fixed is a baseline here; the spec's law is {c.law})",
                 status="warning", method="samples")  # fmt: skip
