"""The input gain B(x) of (2) is invertible where the controller runs (CONTRACT.md 5.4).

Every law uses B(y_k)^-1.  For a constant B that is one number; for a state-dependent B
(a two-link arm's M(q)^-1) the check evaluates rcond_1(B(x)) at x0 of every scenario and at
every sample of the scenario's simulated trajectory (the spec's law, the design's own
functions in CasADi's VM, nothing written), with B from the Jacobian of the spec's ODEs,
not from the regular form under test.
"""

from __future__ import annotations

import numpy as np

from ..derivation.design import Design
from .base import Check, check, rcond_many


@check
def input_gain_rcond_5_4(d: Design) -> Check:
    """5.4: rcond_1(B(x)) >= 1e-12 at x0 of every scenario and along its simulated trajectory."""
    from ..core.numeric import RCOND_MIN, rcond_1
    from .artifacts import memory_artifacts
    from .independent import code_independent

    ref = code_independent(d)  # B at the physical states of the runs (z = T(x) with plant.output: 5.10)
    gain = ref.input_gain()
    spec = d.spec
    p = np.array([float(d.values.get(s, 0.0) or 0.0) for s in ref.params])  # only the plant's entries matter
    if d.B_inv is None:  # a constant B: one number, wherever the plant is
        sc = spec.scenario()
        rc = rcond_1(gain(np.asarray(sc.x0, float), p)[0])
        return Check(
            "input_gain_rcond_5_4",
            "5.4",
            rc >= RCOND_MIN,
            f"B is constant: rcond_1(B) = {rc:.6g} (need >= {RCOND_MIN:g})",
            residual=None,
            method="numeric",
        )
    art = memory_artifacts(d)
    from ..engines.simulator import simulate

    worst, where, parts = np.inf, "", []
    for name, sc in spec.scenarios.items():
        with np.errstate(all="ignore"):
            res = simulate(art, name, spec.controller.law, force=True)
        X = np.vstack([res.x, res.x_final]) if res.status == "ok" else res.x
        X = X[np.all(np.isfinite(X), axis=1)]
        rcs = rcond_many(gain(np.vstack([np.asarray(sc.x0, float), X]), p))
        lo = float(rcs.min())
        parts.append(f"{name}: {lo:.3g} at x0 and {len(X)} samples ({res.status})")
        if lo < worst:
            worst, where = lo, name
    ok = worst >= RCOND_MIN
    return Check(
        "input_gain_rcond_5_4",
        "5.4",
        ok,
        f"B(x) depends on the states: min rcond_1(B(x)) at x0 and along the trajectory (law "
        f"{spec.controller.law}) = {worst:.3g} in scenario {where} (need >= {RCOND_MIN:g}); " + "; ".join(parts),
        residual=None,
        method="samples",
    )
