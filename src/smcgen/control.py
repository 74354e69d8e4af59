"""``smcgen.control``: the name CONTRACT §5.6 gives the python-control interop.

The code lives in :mod:`smcgen.interop.python_control` (issue 21: the stage packages); this module keeps the
contract's name, ``smcgen.control.closed_loop_iosys`` word for word.
"""

from __future__ import annotations

from .interop.python_control import (
    closed_loop_iosys,
    controller_iosys,
    mismatch_step_function,
    plant_iosys,
    rk4_step_function,
)

__all__ = ["closed_loop_iosys", "controller_iosys", "mismatch_step_function", "plant_iosys", "rk4_step_function"]
