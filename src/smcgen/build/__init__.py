"""The build layer above the derivation and the runtime: `pipeline.generate` (derive, verify, write, the
generation cache) and `provenance` (regenerate and compare, trust, `open_artifacts`, `verify_all`).
"""
