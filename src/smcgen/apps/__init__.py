"""Applications built on the public API: paper, sweep, export, tune.

Each application imports only the public API of smcgen (the names of the top-level
``smcgen`` namespace and the ``__all__`` of its public modules), so it runs the same from
an installed wheel as from a checkout, and is an example of what the library offers.
"""
