"""Law ``barrier``: (29) from t = 0, i.e. the adaptive law's functions started in the barrier phase (mode_0 = 1).

It owns no generated functions: :attr:`Barrier.function` is ``"adaptive"``, and only the
initial controller state differs.  ``Artifacts.controller("barrier")`` therefore refuses
and says to use the adaptive function with ``initial_controller_state("barrier")``.
"""

from __future__ import annotations

from typing import ClassVar

from .ntsm import ProposedLaw

__all__ = ["Barrier"]


class Barrier(ProposedLaw):
    name: ClassVar[str] = "barrier"
    title: ClassVar[str] = "(29) from t = 0: the adaptive law's functions started in the barrier phase"
    short: ClassVar[str] = "(29) from t = 0"
    function: ClassVar[str] = "adaptive"
    initial_mode: ClassVar[float] = 1.0
    adapts: ClassVar[bool] = True
    quasi_sliding: ClassVar[str | None] = "barrier_phase"
    identities: ClassVar[tuple[str, ...]] = ("sigma_dot_29", "state_updates")
    update_text: ClassVar[tuple[str, ...]] = ("I += dt sig(s)^(a/b)", "v_a += dt Gamma |sigma| before the switch")
