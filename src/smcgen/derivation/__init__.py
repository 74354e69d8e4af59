"""The derivation (the paper's section 2-3): `design.derive` builds s, phi, (4)-(29) and every law's
expressions from a spec, with P solved from (3).
"""
