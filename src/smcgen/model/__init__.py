"""The spec and the plant's forms (CONTRACT §1-§2): `spec` parses and validates a spec file, `expr` is the
expression whitelist, `regform` the regular form (1)-(2), `normal_form` the z-coordinates of a plant given
physically (§5.10), `observer` Levant's differentiator (§5.10), `to_casadi` the SymPy -> CasADi translation.
"""
