"""The interface of a control law: a runtime descriptor and its symbolic expressions.

A law is one object (one module under :mod:`smcgen.laws`) with two faces:

* **runtime** (NumPy only, recorded in the manifest): its name, which generated functions run
  it, the layout and initial value of its controller state, the spec table it needs and the
  parameters of ``p`` it reads.  :mod:`smcgen.runtime`, :mod:`smcgen.simulator`,
  :mod:`smcgen.gate` and :mod:`smcgen.apps.export` use only this face.
* **symbolic** (:meth:`Law.expressions`): u, s, sigma, vhat, the guard and switch flags and
  the controller-state update as SymPy expressions, built on the shared design context
  (:class:`smcgen.design.DesignContext`).  SymPy is imported inside that method only, so
  importing a law never imports SymPy (the runtime stays SymPy-free).

Adding a law is one new module with a subclass of :class:`Law` and one line in
:data:`smcgen.laws.REGISTRY`; codegen, the runtime, the simulator, the engines, export and
verify iterate over the registry instead of branching on names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

if TYPE_CHECKING:
    from .context import DesignContext

__all__ = ["LOG_FIELDS", "Law", "LawExpressions", "Tables", "log_fields"]

#: what every step and controller function logs, per sample (CONTRACT.md section 3)
LOG_FIELDS = ("u", "s", "sigma", "vhat", "mode", "guard", "switched")

#: the symbolic face: keys "state" (the controller-state symbols, in xc order), "u", "s",
#: "sigma", "vhat", "mode", "guard", "switched", "state_next" (SymPy objects)
LawExpressions = dict[str, Any]


class Tables(Protocol):
    """What a law asks of a spec's controller to know whether it can be derived.

    Both :class:`smcgen.spec.Controller` (exact numbers) and
    :class:`smcgen.rules.ControllerValues` (plain numbers) have these.
    """

    @property
    def proposed(self) -> bool: ...

    @property
    def reference(self) -> Any: ...

    @property
    def super_twisting(self) -> Any: ...


def log_fields(m: int) -> list[str]:
    """Names of the log vector ``[u, s, sigma, vhat, mode, guard, switched]`` (3m + 4 entries)."""
    r = range(1, m + 1)
    return (
        [f"u{i}" for i in r] + [f"s{i}" for i in r] + [f"sigma{i}" for i in r] + ["vhat", "mode", "guard", "switched"]
    )


@dataclass(frozen=True)
class Law:
    """One control law (subclassed once per law module)."""

    #: the name in the spec (``controller.law``) and on the command line (``--law``)
    name: ClassVar[str]
    #: one line for ``--help`` and the docs
    title: ClassVar[str]
    #: the laws whose generated functions this one runs (``barrier`` runs ``adaptive``'s from mode 1)
    function: ClassVar[str]
    #: the ``[controller.<table>]`` the law needs, if any
    table: ClassVar[str | None] = None
    #: parameters of ``p`` (manifest names, e.g. ``mu``, ``reference.G``) the law reads besides the surface's
    parameters: ClassVar[tuple[str, ...]] = ()

    def state_names(self, m: int) -> list[str]:
        """Names of the controller state ``xc`` (the generated functions' ``xc`` input)."""
        raise NotImplementedError

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        """xc_0 from the resolved controller values (``va0``, ``reference.k0``, ...)."""
        raise NotImplementedError

    def available(self, c: Tables) -> bool:
        """Whether a spec with this ``[controller]`` table can derive (and so run) the law."""
        raise NotImplementedError

    def integrators(self, m: int) -> list[int]:
        """Indices in ``xc`` of the integrator states that ``anti_windup = "freeze"`` holds (CONTRACT.md 5.3)."""
        return []

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        """The symbolic law (only for laws that own their functions: ``function == name``)."""
        raise NotImplementedError

    def descriptor(self, m: int, function_prefix: str) -> dict[str, Any]:
        """The runtime face as recorded in the manifest's ``laws`` table."""
        return {
            "title": self.title,
            "function": self.function,
            "step": f"{function_prefix}_step_{self.function}",
            "controller": f"{function_prefix}_controller_{self.function}",
            "controller_state": self.state_names(m),
            "parameters": list(self.parameters),
            "table": self.table,
        }
