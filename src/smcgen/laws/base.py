"""The interface of a control law: a runtime descriptor and its symbolic expressions.

A law is one object (one module under :mod:`smcgen.laws`) with two faces:

* **runtime** (NumPy only, recorded in the manifest): its name, which generated functions run
  it, the layout and initial value of its controller state, the spec table it needs and the
  parameters of ``p`` it reads.  :mod:`smcgen.runtime.loader`, :mod:`smcgen.engines.simulator`,
  :mod:`smcgen.runtime.gate` and :mod:`smcgen.apps.export` use only this face.
* **symbolic** (:meth:`Law.expressions`): u, s, sigma, vhat, the guard and switch flags and
  the controller-state update as SymPy expressions, built on the shared design context
  (:class:`smcgen.derivation.design.DesignContext`).  SymPy is imported inside that method only, so
  importing a law never imports SymPy (the runtime stays SymPy-free).

Adding a law is one new module with a subclass of :class:`Law` and one line in
:data:`smcgen.laws.REGISTRY`; codegen, the runtime, the simulator, the engines, export and
verify iterate over the registry instead of branching on names.

What a law declares (``tests/test_law_registry.py`` fails for a law that lacks one):

* its **parameters** (:attr:`Law.params`: key, rule, default, role, description) and the
  ``[controller.<table>]`` they live in (:attr:`Law.table`), or the top-level ``[controller]`` keys
  it requires (:attr:`Law.requires`); :mod:`smcgen.core.rules` validates a table from these, the gate
  accepts and packs the overrides ``<table>.<key>``, :mod:`smcgen.derivation.design` makes one symbol per
  gain, named by the key and looked up as ``ctx.sym["<table>.<key>"]`` (two laws with a ``k1``
  never share a symbol);
* its **controller state** (:meth:`Law.state_names`, :meth:`Law.initial_state`) and which of it
  ``anti_windup = "freeze"`` holds (:meth:`Law.integrators`, CONTRACT.md 5.3);
* its **update semantics** for verify (:meth:`Law.update_reference`, NumPy from the contract's
  words, compared with the generated functions by ``state_updates``);
* its **design checks** (:meth:`Law.check_exact` on the spec path, :meth:`Law.check_numeric` in
  the gate) and the sampled-band analysis of (17)-(24) that applies to it
  (:attr:`Law.quasi_sliding`);
* its **verify identities** (:attr:`Law.identities`: the checks that prove it, and
  :attr:`Law.closed_loop`, the sliding dynamics that u must produce, which
  :mod:`smcgen.verify.closed_loop` turns into a check).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from ..core import rules
from ..core.errors import SpecError

if TYPE_CHECKING:
    import numpy as np

    from .context import DesignContext

__all__ = [
    "IMPLICIT",
    "LOG_FIELDS",
    "PARAM_KINDS",
    "PARAM_ROLES",
    "QUASI_SLIDING",
    "ClosedLoop",
    "FromKey",
    "Law",
    "LawExpressions",
    "LawTable",
    "LogLayout",
    "Param",
    "Tables",
    "UpdatePoint",
    "log_fields",
]

#: the rules a law's parameter may follow (:meth:`Param.validate`)
PARAM_KINDS = ("positive", "nonneg", "positives", "matrix", "exponent")
#: what a parameter is: an entry of ``p`` (a gain: overridable, tunable), the initial controller
#: state only (overridable, not in ``p``) or structure baked into the generated code (not overridable)
PARAM_ROLES = ("gain", "initial", "structural")
#: the implicit inclusion of switching code 3 (CONTRACT.md 5.11) a law's multiplier solves, as
#: ``verify``'s ``implicit_inclusion_5_11`` forms it: on sigma of (12) in the unit ball (the proposed laws, (I1)-(I3)),
#: channel by channel on [1]'s sigma_r ((I4)), or the implicit super-twisting step on s ((I5)-(I7);
#: the law gives its per-channel gains with :meth:`Law.implicit_gains`)
IMPLICIT = ("ball", "channels", "twisting")
#: the analysis of the sampled band (17)-(24) that ``quasi_sliding_band`` runs for a law: the fixed
#: gain v, the adaptive gain with the switch (22), the barrier phase from t = 0; None: not applicable
QUASI_SLIDING = ("bound", "switch", "barrier_phase")


@dataclass(frozen=True)
class FromKey:
    """A parameter's default: the value of a top-level ``[controller]`` key (validated by its own rule)."""

    key: str


@dataclass(frozen=True)
class Param:
    """One key of a law's ``[controller.<table>]``: its rule, default, role and meaning."""

    key: str
    kind: str  # one of PARAM_KINDS
    doc: str  # one line for the docs; for a structural key, why it cannot be overridden
    default: Any = None  # None: required; FromKey: another [controller] key; else a TOML value
    role: str = "gain"  # one of PARAM_ROLES

    def __post_init__(self) -> None:
        if self.kind not in PARAM_KINDS:
            raise ValueError(f"Param {self.key}: kind expected one of {PARAM_KINDS}, found {self.kind!r}")
        if self.role not in PARAM_ROLES:
            raise ValueError(f"Param {self.key}: role expected one of {PARAM_ROLES}, found {self.role!r}")

    @property
    def required(self) -> bool:
        return self.default is None

    def validate(self, value: Any, where: str, m: int, r: int) -> Any:
        """The TOML value checked by this parameter's rule (plain Python numbers; SpecError naming ``where``)."""
        if self.kind == "positive":
            return rules.positive(value, where)
        if self.kind == "nonneg":
            return rules.nonneg(value, where)
        if self.kind == "positives":  # a number, or one positive number per input
            return rules.positive_vector(value, where, m) if isinstance(value, list) else rules.positive(value, where)
        if self.kind == "matrix":
            return rules.matrix(value, where, m, r)
        return rules.exponent(value, where)

    def shape(self, m: int, r: int) -> tuple[int, ...]:
        """The shape of the parameter in ``p`` (a number: ``()``; ``positives``: m values)."""
        return {"matrix": (m, r), "positives": (m,)}.get(self.kind, ())


class LawTable(Mapping[str, Any]):
    """One law's ``[controller.<table>]``, validated, defaults filled in; keys also as attributes (``t.k1``)."""

    __slots__ = ("_values", "name")

    def __init__(self, name: str, values: Mapping[str, Any]) -> None:
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "_values", dict(values))

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __getattr__(self, key: str) -> Any:
        try:
            return object.__getattribute__(self, "_values")[key]
        except KeyError:
            raise AttributeError(f"[controller.{self.name}] has no key {key!r}") from None

    def __setattr__(self, key: str, value: Any) -> None:
        raise AttributeError("LawTable is read-only")

    def __reduce__(self) -> tuple[Any, ...]:  # pickle and copy (sweep workers, tune): rebuilt, not set
        return (LawTable, (self.name, self._values))

    def __repr__(self) -> str:
        return f"LawTable({self.name!r}, {self._values!r})"

    def replace(self, convert: Callable[[Param, Any], Any], params: tuple[Param, ...]) -> LawTable:
        """The same table with every value converted (e.g. to exact SymPy numbers on the spec path)."""
        return LawTable(self.name, {p.key: convert(p, self._values[p.key]) for p in params})


@dataclass(frozen=True)
class UpdatePoint:
    """One random point of verify's ``state_updates``: what verify computed from its own primitives.

    ``s`` is s of (4) written from the contract (phi of (5)-(6), C1 = F - Phi A12^T P), ``sw`` the
    spec's switching function by its name, ``controller`` the spec's :class:`smcgen.model.spec.Controller`.
    """

    x1: np.ndarray
    x2: np.ndarray
    s: np.ndarray
    xc: np.ndarray
    dt: float
    A11: np.ndarray
    A12: np.ndarray
    sw: Callable[[np.ndarray], np.ndarray]
    controller: Any


@dataclass(frozen=True)
class ClosedLoop:
    """A law's sliding dynamics on s of (4): with its u, s' = target + w identically (a verify identity).

    :mod:`smcgen.verify.closed_loop` registers one check per law that declares this, named ``check``;
    ``target(d, expressions, s)`` builds the target from the contract's definition (sign, abs, square
    root) on the design's symbols.  ``listed_when_absent``: the check is listed (skipped) in designs
    without the law too (super-twisting's, as recorded manifests have it); otherwise only where derived.
    """

    check: str  # the check's name (e.g. super_twisting_5_1)
    equation: str  # e.g. "CONTRACT 5.1"
    section: str  # where u is defined, e.g. "5.1"
    text: str  # the target as written, e.g. "-k1 sig(s)^(1/2) + z"
    note: str = ""  # appended to the passing detail
    target: Callable[[Any, LawExpressions, Any], Any] | None = None
    listed_when_absent: bool = False


#: what every step and controller function logs, per sample (CONTRACT.md section 3)
LOG_FIELDS = ("u", "s", "sigma", "vhat", "mode", "guard", "switched")

#: the symbolic face: keys "state" (the controller-state symbols, in xc order), "u", "s",
#: "sigma", "vhat", "mode", "guard", "switched", "state_next" (SymPy objects)
LawExpressions = dict[str, Any]


class Tables(Protocol):
    """What a law asks of a spec's controller to know whether it can be derived.

    Both :class:`smcgen.model.spec.Controller` (exact numbers) and
    :class:`smcgen.core.rules.ControllerValues` (plain numbers) have these.
    """

    @property
    def proposed(self) -> bool: ...

    @property
    def tables(self) -> Mapping[str, Any]: ...


@dataclass(frozen=True)
class LogLayout:
    """Where each quantity sits in the log vector of the step and the controller (CONTRACT.md section 3).

    ``[u (m), s (m), sigma (m), vhat, mode, guard, switched]`` (3m + 4 entries, :func:`log_fields`); with
    actuator limits (5.3) the commanded ``u_cmd`` (m) follows, with an observer (5.10) its estimates (n).
    The same layout starts the independent evaluation's vector in verify (which appends ``state_next``).
    One object, so that no module slices the log by hand.
    """

    m: int
    ucmd: int = 0  # entries of the commanded u after the base fields (m with actuator limits)
    estimates: int = 0  # entries of the observer's estimates after those (n with [observer])

    @property
    def u(self) -> slice:
        return slice(0, self.m)

    @property
    def s(self) -> slice:
        return slice(self.m, 2 * self.m)

    @property
    def sigma(self) -> slice:
        return slice(2 * self.m, 3 * self.m)

    @property
    def vhat(self) -> int:
        return 3 * self.m

    @property
    def mode(self) -> int:
        return 3 * self.m + 1

    @property
    def guard(self) -> int:
        return 3 * self.m + 2

    @property
    def switched(self) -> int:
        return 3 * self.m + 3

    @property
    def base(self) -> int:
        """The entries of section 3's fields (3m + 4): where the extras (or verify's ``state_next``) start."""
        return 3 * self.m + 4

    @property
    def u_cmd(self) -> slice:
        return slice(self.base, self.base + self.ucmd)

    @property
    def est(self) -> slice:
        return slice(self.base + self.ucmd, self.base + self.ucmd + self.estimates)

    @property
    def size(self) -> int:
        return self.base + self.ucmd + self.estimates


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
    #: a few words for messages ("the method of [1]")
    short: ClassVar[str]
    #: the laws whose generated functions this one runs (``barrier`` runs ``adaptive``'s from mode 1)
    function: ClassVar[str]
    #: the ``[controller.<table>]`` the law needs, if any
    table: ClassVar[str | None] = None
    #: the keys of that table (with their rules, defaults and roles)
    params: ClassVar[tuple[Param, ...]] = ()
    #: what the law needs of its table, for the message of a spec without it ("k1 and k2")
    needs: ClassVar[str] = ""
    #: top-level ``[controller]`` keys the law requires (missing: "missing required key")
    requires: ClassVar[tuple[str, ...]] = ()
    #: more required top-level keys, each with why (``{"v": "the known bound v"}``), checked after the rest
    requires_why: ClassVar[Mapping[str, str]] = {}
    #: top-level parameters of ``p`` (manifest names) the law reads besides the surface's (the proposed laws')
    surface_parameters: ClassVar[tuple[str, ...]] = ()
    #: one of the paper's laws (13), (21)-(24), (29): ``verify`` prints the notes on the paper's proofs
    paper: ClassVar[bool] = False
    #: which analysis of the sampled band (17)-(24) applies (:data:`QUASI_SLIDING`), None: none
    quasi_sliding: ClassVar[str | None] = None
    #: the checks of :mod:`smcgen.verify` that prove the law (its identities)
    identities: ClassVar[tuple[str, ...]] = ()
    #: the sliding dynamics its u must produce (a verify identity of its own), if it declares one
    closed_loop: ClassVar[ClosedLoop | None] = None
    #: the controller-state updates as ``state_updates``' detail words them ("z -= dt k2 sw(s)")
    update_text: ClassVar[tuple[str, ...]] = ()
    #: the one-step inclusion its switching code 3 solves (:data:`IMPLICIT`; CONTRACT.md 5.11, docs/laws.md)
    implicit: ClassVar[str | None] = None

    @property
    def parameters(self) -> tuple[str, ...]:
        """Parameters of ``p`` (manifest names, e.g. ``mu``, ``reference.G``) the law reads besides the surface's."""
        return self.surface_parameters + tuple(f"{self.table}.{q.key}" for q in self.params if q.role == "gain")

    def key(self, param: str) -> str:
        """The override / manifest / symbol name of one of this law's table keys (``super_twisting.k1``)."""
        return f"{self.table}.{param}"

    def state_names(self, m: int) -> list[str]:
        """Names of the controller state ``xc`` (the generated functions' ``xc`` input)."""
        raise NotImplementedError

    def initial_state(self, m: int, values: Mapping[str, Any]) -> list[float]:
        """xc_0 from the resolved controller values (``va0``, ``reference.k0``, ...)."""
        raise NotImplementedError

    def available(self, c: Tables) -> bool:
        """Whether a spec with this ``[controller]`` table can derive (and so run) the law."""
        if self.table is not None:
            return c.tables.get(self.table) is not None
        return c.proposed

    def integrators(self, m: int) -> list[int]:
        """Indices in ``xc`` of the integrator states that ``anti_windup = "freeze"`` holds (CONTRACT.md 5.3)."""
        return []

    def expressions(self, ctx: DesignContext) -> LawExpressions:
        """The symbolic law (only for laws that own their functions: ``function == name``)."""
        raise NotImplementedError

    def update_reference(self, pt: UpdatePoint) -> dict[str, np.ndarray]:
        """What the law's logged s, sigma and next controller state must be at ``pt`` (NumPy, CONTRACT.md words).

        Keys among ``"s"``, ``"sigma"``, ``"state_next"`` (a prefix of ``xc_{k+1}``: the entries the
        contract defines by a formula); ``state_updates`` compares them with the generated functions.
        """
        raise NotImplementedError(f"law {self.name!r} declares no update semantics (Law.update_reference)")

    def implicit_gains(self, table: Any, xc: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """k1 and k2 per channel at ``xc`` (``implicit == "twisting"`` only)."""
        raise NotImplementedError(f"law {self.name!r} has no super-twisting gains")

    def parse_table(self, raw: Any, controller: Mapping[str, Any], m: int, r: int) -> LawTable:
        """``[controller.<table>]`` validated by :attr:`params` (defaults filled in; SpecError naming the key).

        ``controller`` holds the validated top-level keys a :class:`FromKey` default reads.
        """
        w = f"controller.{self.table}"
        assert self.table is not None
        keys = [q.key for q in self.params]
        if not isinstance(raw, dict):
            what = f"a table {{{', '.join(keys)}}}" if all(q.required for q in self.params) else "a table"
            raise SpecError(f"{w}: expected {what}, found {rules.kind(raw)} {rules.show(raw)}")
        rules.check_keys(raw, w, set(keys), {q.key for q in self.params if q.required})
        out: dict[str, Any] = {}
        for q in self.params:
            if q.key in raw:
                out[q.key] = q.validate(raw[q.key], f"{w}.{q.key}", m, r)
            elif isinstance(q.default, FromKey):
                if controller.get(q.default.key) is None:
                    raise SpecError(
                        f"{w}.{q.key}: missing required key (controller.{q.default.key} is not given to default it)"
                    )
                out[q.key] = controller[q.default.key]
            else:
                out[q.key] = q.validate(q.default, f"{w}.{q.key}", m, r)
        return LawTable(self.table, out)

    def check_exact(self, table: LawTable, rf: Any, plant: Any) -> None:
        """Spec-path design rules of the table that need the regular form (SpecError, exit 2); none by default."""

    def check_numeric(self, table: LawTable, A11: np.ndarray, A12: np.ndarray) -> None:
        """The gate's numeric counterpart of :meth:`check_exact`, for a run of this law; none by default."""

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
