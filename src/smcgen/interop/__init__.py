"""Interop with other tools: `python_control` (python-control I/O systems, CONTRACT §5.6; its contract name
is :mod:`smcgen.control`).
"""
