"""The control laws, one module each, and their registry.

===========================  ==================================================  ===============================
``fixed``                    (13) with the known disturbance bound v             :mod:`.fixed`
``adaptive``                 (21)-(24): adaptive gain, then the barrier (24)     :mod:`.adaptive`
``barrier``                  (29) from t = 0 (adaptive's functions, mode_0 = 1)  :mod:`.barrier`
``reference``                the comparison method of [1], reconstructed         :mod:`.reference`
``super_twisting``           Levant's super-twisting algorithm on s of (4)       :mod:`.super_twisting`
``adaptive_super_twisting``  super-twisting with adaptive gains (5.7)            :mod:`.adaptive_super_twisting`
===========================  ==================================================  ===============================

Importing this package imports no SymPy (the runtime uses it); each law's symbolic face
imports SymPy when it is called (:mod:`smcgen.laws.base`).  To add a law: a module with a
:class:`~smcgen.laws.base.Law` subclass, and one entry in :data:`REGISTRY`.
"""

from __future__ import annotations

from ..core.errors import SpecError
from .adaptive import Adaptive
from .adaptive_super_twisting import AdaptiveSuperTwisting
from .barrier import Barrier
from .base import LOG_FIELDS, Law, LawExpressions, LogLayout, log_fields
from .fixed import Fixed
from .reference import Reference
from .super_twisting import SuperTwisting

__all__ = [
    "LAW_NAMES",
    "LOG_FIELDS",
    "REGISTRY",
    "Law",
    "LawExpressions",
    "LawName",
    "LogLayout",
    "get_law",
    "log_fields",
]

#: a law's name: a key of :data:`REGISTRY` (checked by :func:`get_law`)
LawName = str

#: every law, in the order of the docs and of ``--law``'s choices
REGISTRY: dict[str, Law] = {
    law.name: law for law in (Fixed(), Adaptive(), Barrier(), Reference(), SuperTwisting(), AdaptiveSuperTwisting())
}
LAW_NAMES: tuple[str, ...] = tuple(REGISTRY)


def get_law(name: str) -> Law:
    """The law called ``name``; :class:`SpecError` naming the known ones otherwise."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise SpecError(f"law: expected one of {list(LAW_NAMES)}, found {name!r}") from None
