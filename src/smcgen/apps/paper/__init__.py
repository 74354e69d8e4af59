"""``smcgen paper``: the paper's section 4 reproduced (figures, tables, claims, audit).

:func:`run_paper` is the command; :mod:`.audit` writes ``docs/paper_audit.md``
(``python -m smcgen.apps.paper.audit``), :mod:`.claims` the claims of section 4 with their conditions
(``claims.json`` and the claims table of ``results.md``), :mod:`.compare` the paper against ours side by
side and the baselines at matched control effort, :mod:`.study` the runs (metrics, sweeps, the
matched-effort bisection), :mod:`.figures` Figures 2-10, :mod:`.chaos` the open-loop Lyapunov analysis
of the plant.
The paper spec ships with the package (``plasma_torch.toml``, a copy of the repository's
``derivation/plasma_torch.toml``).
"""

from __future__ import annotations

from .runner import run_paper

__all__ = ["run_paper"]
