"""Loading generated artifacts: CasADi and NumPy only, never SymPy.

A controller can be shipped with this module alone.  :func:`load_artifacts`
checks the manifest's own digest and the recorded SHA-256 of the C source, then
loads the compiled library from the cache (compiling it if needed); where
there is no C compiler it falls back to CasADi's VM on the serialized
functions, says so on stderr and records it (``Artifacts.backend``).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import CodegenError, CompilerNotFound, SmcgenWarning, SpecError
from .gate import Resolved, resolve
from .manifest import MANIFEST, Manifest, inspect_artifacts, manifest_digest

__all__ = ["MANIFEST", "Artifacts", "NumpyController", "load_artifacts", "manifest_digest", "stale_reason"]


def stale_reason(folder: str | Path, spec_hash: str | None) -> str | None:
    """Why the artifacts in ``folder`` cannot serve a spec of content hash ``spec_hash`` (``None``: current).

    :func:`smcgen.manifest.inspect_artifacts` gives the parsed manifest too.
    """
    return inspect_artifacts(folder, spec_hash)[1]


@dataclass
class Artifacts:
    """A loaded artifact set: the manifest and callable CasADi functions.

    Every number of a run goes through :meth:`resolve` (:mod:`smcgen.gate`): overrides are
    checked by the spec's rules and the design checks, and P is re-solved from (3).
    """

    folder: Path
    manifest: Manifest
    backend: str  # "compiled" or "vm"
    library: Path | None
    build: dict[str, Any] | None
    _functions: dict[str, ca.Function] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.manifest.name

    @property
    def n(self) -> int:
        return self.manifest.n

    @property
    def m(self) -> int:
        return self.manifest.m

    @property
    def laws(self) -> list[str]:
        """Every law these artifacts run, in the registry's order."""
        return self.manifest.law_names

    def function(self, name: str) -> ca.Function:
        """The generated function ``name`` (compiled, or the VM fallback)."""
        if name not in self._functions:
            if name not in self.manifest["functions"]:
                raise CodegenError(f"the artifacts have no function {name!r}")
            if self.backend == "compiled":
                self._functions[name] = ca.external(name, str(self.library))
            else:
                self._functions[name] = self.manifest.deserialize(name)
        return self._functions[name]

    def law_entry(self, law: str) -> dict[str, Any]:
        """The law's runtime descriptor as recorded in the manifest (:mod:`smcgen.laws`)."""
        from .laws import LAW_NAMES, REGISTRY

        if law not in self.manifest["laws"]:
            if law not in LAW_NAMES:
                raise SpecError(f"--law: expected one of {list(LAW_NAMES)}, found {law!r}")
            table = REGISTRY[law].table
            extra = f" (add a [controller.{table}] table to the spec)" if table else ""
            raise SpecError(f"--law: the artifacts have no law {law!r}; they have {self.laws}{extra}")
        return dict(self.manifest["laws"][law])

    def _own(self, law: str) -> dict[str, Any]:
        entry = self.law_entry(law)
        if entry["function"] != law:
            raise SpecError(
                f"law {law!r} has no functions of its own: it runs {entry['function']!r}'s from another initial "
                f"controller state; use step({entry['function']!r}) / controller({entry['function']!r}) with "
                f"initial_controller_state({law!r})"
            )
        return entry

    def step(self, law: str) -> ca.Function:
        """``<name>_step_<law>(x, xc, p, w, nz, dt) -> (x_next, xc_next, log)`` (CONTRACT.md section 3)."""
        return self.function(self._own(law)["step"])

    def controller(self, law: str) -> ca.Function:
        """``<name>_controller_<law>(y, xc, p, dt) -> (u, xc_next, log)``; ``barrier`` refuses (see :meth:`step`)."""
        return self.function(self._own(law)["controller"])

    def step_for(self, law: str) -> ca.Function:
        """The step function that runs ``law`` (``barrier``: the adaptive law's)."""
        return self.function(self.law_entry(law)["step"])

    def controller_for(self, law: str) -> ca.Function:
        """The controller function that runs ``law`` (``barrier``: the adaptive law's)."""
        return self.function(self.law_entry(law)["controller"])

    def scenario(self, name: str | None = None) -> dict[str, Any]:
        """The manifest's entry of scenario ``name`` (default ``nominal``, else the spec's first)."""
        scen = self.manifest["scenarios"]
        if name is None:
            name = self.manifest.default_scenario
        if name not in scen:
            raise SpecError(f"--scenario: no scenario named {name!r}; the spec has {self.manifest.scenario_names}")
        return dict(scen[name], name=name)

    def resolve(
        self,
        law: str | None = None,
        scenario: str | None = None,
        overrides: dict[str, Any] | None = None,
        *,
        x0: Any = None,
        noise_seed: int | None = None,
        force: bool = False,
    ) -> Resolved:
        """The checked numbers of a run (:func:`smcgen.gate.resolve`)."""
        return resolve(self.manifest, law, scenario, overrides, x0=x0, noise_seed=noise_seed, force=force)

    def parameter_vector(
        self,
        overrides: dict[str, Any] | None = None,
        x0: Any = None,
        *,
        law: str | None = None,
        scenario: str | None = None,
        force: bool = False,
    ) -> np.ndarray:
        """The parameter vector ``p`` of a run, packed by the gate (a writable copy).

        ``overrides`` use the spec's keys (CONTRACT.md 5.6); ``x1_ref`` defaults to the x1
        part of ``x0`` (the scenario's unless given); P is re-solved from (3).
        """
        return self.resolve(law, scenario, overrides, x0=x0, force=force).p.copy()

    def initial_controller_state(
        self, law: str, overrides: dict[str, Any] | None = None, *, scenario: str | None = None
    ) -> np.ndarray:
        """xc_0 of ``law`` (``barrier``: mode_0 = 1) with these overrides (a writable copy)."""
        return self.resolve(law, scenario, overrides).xc0.copy()

    def parameter_names(self) -> list[str]:
        return [e.name for e in self.manifest.parameters]

    # ------------------------------------------------------------------ CasADi and NumPy at the boundary

    def _function_name(self, name: str) -> str:
        """``name`` as a generated function's name: as given, or with the ``<name>_`` prefix added."""
        functions = self.manifest["functions"]
        if name in functions:
            return name
        if f"{self.name}_{name}" in functions:
            return f"{self.name}_{name}"
        raise CodegenError(f"the artifacts have no function {name!r}; they have {sorted(functions)}")

    def casadi_function(self, name: str, differentiable: bool = True) -> ca.Function:
        """The generated function ``name`` as a CasADi function, for one's own CasADi code.

        ``name`` is a function of the manifest (``plasma_torch_controller_adaptive``) or the same
        without the plant's prefix (``controller_adaptive``, ``rhs``, ``step_fixed``, ``w_nominal``).

        ``differentiable=True`` (default): the SX function deserialized from the manifest, the
        very expression graph the C code was generated from.  It can be called on SX or MX
        symbols, embedded in an optimal control problem (``casadi.Opti``, ``nlpsol``), and
        differentiated by CasADi's algorithmic differentiation (``casadi.jacobian``,
        ``Function.jacobian()``, ``hessian``) with respect to every input: y (or x), the
        controller state, ``p`` (so with respect to gains, F, P and plant parameters) and dt.
        What the derivatives are worth depends on the law's nonsmooth parts:

        - ``sign`` (``switching = "sign"``, the paper's) has derivative 0 everywhere in CasADi:
          the switching term then contributes nothing to a gradient, which is no useful
          derivative of a discontinuous law.  The smooth switching ``switching = "sat"`` (a
          derivative of 1/delta inside the boundary layer, 0 outside) or ``"tanh"`` (smooth
          everywhere) does have one: choose it with ``overrides={"switching": "tanh",
          "boundary_layer": ...}`` in :meth:`resolve` (both are runtime parameters of ``p``).
        - ``sig(s)^(a/b) = sign(s) |s|^(a/b)`` is differentiable (1 < a/b < 2); super-twisting's
          ``|s|^(1/2)`` has an infinite derivative at s = 0 (NaN there).
        - the phase logic (``mode``, the switch rule (22), the guard) is ``if_else`` on
          comparisons: the derivative is that of the branch taken, the choice has none; the
          mode and the barrier's ``|sigma|`` (a norm: NaN derivative at sigma = 0) make v_hat of
          (24) differentiable only away from sigma = 0 and the switch.
        - plant terms such as ``abs`` and ``min``/``max`` are differentiated piecewise.

        ``differentiable=False``: :meth:`function`, the compiled library's function (or the VM
        fallback); faster, numeric inputs only.
        """
        full = self._function_name(name)
        if not differentiable:
            return self.function(full)
        return self.manifest.deserialize(full)

    def numpy_function(self, name: str) -> Callable[..., Any]:
        """The generated function ``name`` (as in :meth:`casadi_function`) called with and returning NumPy arrays.

        The callable takes array-likes (vectors as 1-D arrays) in the function's input order and
        returns NumPy float arrays: the vectors (the lower-case outputs ``xdot``, ``u``,
        ``xc_next``, ``log``, ``x_next``, ``w``) as 1-D arrays, the matrices (the upper-case
        ``A11``, ``A12``, ``B`` of ``blocks``) as 2-D ones whatever their shape; one array for a
        function with one output, else a tuple.  It runs the compiled function.
        """
        fn = self.function(self._function_name(name))
        shapes = [(fn.size1_out(i), 0 if fn.name_out(i)[:1].islower() else fn.size2_out(i)) for i in range(fn.n_out())]

        def call(*args: Any) -> Any:
            if len(args) != fn.n_in():
                raise SpecError(f"{fn.name()}: expected {fn.n_in()} arguments {fn.name_in()}, found {len(args)}")
            outs = fn.call([np.asarray(a, float) for a in args])
            arrays = tuple(
                np.asarray(o, float).reshape(-1) if c == 0 else np.asarray(o, float).reshape(r, c)
                for o, (r, c) in zip(outs, shapes, strict=True)
            )
            return arrays[0] if len(arrays) == 1 else arrays

        call.__name__ = fn.name()
        call.__doc__ = f"{fn.name()}({', '.join(fn.name_in())}) -> {', '.join(fn.name_out())} (NumPy arrays)"
        return call

    def controller_numpy(
        self,
        law: str | None = None,
        scenario: str | None = None,
        overrides: dict[str, Any] | None = None,
        *,
        force: bool = False,
    ) -> NumpyController:
        """The controller of ``law`` as a small object that holds its state and numbers and speaks NumPy.

        ``ctrl = art.controller_numpy("adaptive", "nominal", {"mu": 100})``; then per sample
        ``u = ctrl(y)`` (y the measured states, a NumPy array of n; u one of m), ``ctrl.log`` the
        last sample's log, ``ctrl.xc`` the controller state, ``ctrl.reset()``.  The numbers are
        those of :meth:`resolve` (the gate: checked, P re-solved from (3)); dt is the
        scenario's.  Feeding it x_k of a run of the same scenario gives that run's u_k.
        """
        rv = self.resolve(law, scenario, overrides, force=force)
        entry = self.law_entry(rv.law)
        return NumpyController(
            law=rv.law,
            function=self.controller_for(rv.law),
            p=np.array(rv.p, float),
            xc0=np.array(rv.xc0, float),
            dt=float(rv.scenario.dt),
            n=self.n,
            m=self.m,
            state_names=tuple(entry["controller_state"]),
        )


def load_artifacts(folder: str | os.PathLike[str], *, spec_hash: str | None = None, allow_vm: bool = True) -> Artifacts:
    """Load the artifacts in ``folder`` (``generated/<name>`` by default in the CLI).

    Raises
    ------
    CodegenError
        If they are missing, stale for ``spec_hash``, altered, or cannot be loaded.
    """
    from .cache import compiled_library, folder_lock

    folder = Path(folder)
    if not folder.is_dir():
        raise CodegenError(f"cannot use the artifacts: no artifacts in {folder}; run `smcgen generate SPEC`")
    with folder_lock(folder, shared=True):  # a generator writing this folder finishes first
        man, reason = inspect_artifacts(folder, spec_hash)
        if reason is not None or man is None:
            raise CodegenError(f"cannot use the artifacts: {reason}; run `smcgen generate SPEC`")
        if man.get("forced"):
            failed = ", ".join(c["name"] for c in man.get("checks", []) if not c.get("passed", True))
            warnings.warn(
                f"the artifacts in {folder} were emitted with --force although the design fails {failed or 'a check'}",
                SmcgenWarning,
                stacklevel=2,
            )
        c_files = [f for f in man["files"] if f.endswith(".c")]
        try:
            lib, build = compiled_library(folder / c_files[0], man["files"][c_files[0]])
            return Artifacts(folder, man, "compiled", lib, build)
        except CompilerNotFound as exc:
            if not allow_vm:
                raise
            warnings.warn(
                f"{exc}; falling back to CasADi's VM (slower), recorded as backend 'vm'", SmcgenWarning, stacklevel=2
            )
            return Artifacts(folder, man, "vm", None, None)


class NumpyController:
    """A generated controller with its state and parameter vector, called with NumPy arrays.

    Made by :meth:`Artifacts.controller_numpy`.  ``u = ctrl(y)`` runs one sample of CONTRACT.md
    section 3 (steps 1-3 and 5: u_k from y_k and the controller state, which then advances);
    ``ctrl.log`` is that sample's log (``u``, ``s``, ``sigma`` as arrays of m; ``vhat``, ``mode``,
    ``guard``, ``switched`` as floats), ``ctrl.k`` the number of samples taken since the last
    :meth:`reset`.
    """

    def __init__(
        self,
        *,
        law: str,
        function: ca.Function,
        p: np.ndarray,
        xc0: np.ndarray,
        dt: float,
        n: int,
        m: int,
        state_names: tuple[str, ...],
    ) -> None:
        self.law = law
        self.function = function
        self.p = p
        self.p.flags.writeable = False
        self.xc0 = xc0
        self.xc0.flags.writeable = False
        self.dt = dt
        self.n, self.m = n, m
        self.state_names = state_names
        self._dt = np.array([dt])
        self.xc = xc0.copy()
        self.k = 0
        self.log: dict[str, Any] | None = None

    def reset(self, xc0: Any = None) -> None:
        """Back to the initial controller state (or ``xc0``), before sample 0."""
        xc = self.xc0 if xc0 is None else np.asarray(xc0, float).reshape(-1)
        if xc.size != self.xc0.size:
            raise SpecError(
                f"reset: expected {self.xc0.size} controller states {list(self.state_names)}, found {xc.size}"
            )
        self.xc = xc.copy()
        self.k = 0
        self.log = None

    def __call__(self, y: Any) -> np.ndarray:
        """u_k for the measurement y_k (n values); the controller state advances to xc_(k+1)."""
        yv = np.asarray(y, float).reshape(-1)
        if yv.size != self.n:
            raise SpecError(f"controller: expected a measurement of {self.n} states, found {yv.size} values")
        u, xc_next, log = self.function.call([yv, self.xc, self.p, self._dt])
        m = self.m
        lv = np.asarray(log, float).reshape(-1)
        self.log = {
            "u": lv[:m].copy(),
            "s": lv[m : 2 * m].copy(),
            "sigma": lv[2 * m : 3 * m].copy(),
            "vhat": float(lv[3 * m]),
            "mode": float(lv[3 * m + 1]),
            "guard": float(lv[3 * m + 2]),
            "switched": float(lv[3 * m + 3]),
        }
        self.xc = np.asarray(xc_next, float).reshape(-1)
        self.k += 1
        return np.asarray(u, float).reshape(-1)

    def __repr__(self) -> str:
        return f"NumpyController(law={self.law!r}, dt={self.dt:g}, k={self.k}, xc={self.xc.tolist()})"
