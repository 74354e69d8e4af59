"""The runtime (what a shipped controller needs; never SymPy or python-control): `loader.load_artifacts`
(trusted folders only, docs/security.md) and `gate`, through which every number of a run passes
(docs/gate.md).
"""
