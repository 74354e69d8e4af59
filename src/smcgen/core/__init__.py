"""The foundation every stage stands on: errors, the spec's number rules, hashing and safe input, TOML,
progress, the result metrics and verdicts, P of (3) (`lyapunov`) and the numeric facts the spec and the gate
share (`numeric`).  NumPy and the standard library at import; nothing here imports another stage.
"""
