"""Specs of growing plants for the regeneration benchmark: m damped chains, n states.

Chain j (j = 1..m) has length l_j (the n states split as evenly as possible);
its states are q{j}_1 .. q{j}_l, with q{j}_i' = -q{j}_i + q{j}_(i+1) (a chain of
integrators, each with unit damping) and, at the top,

    q{j}_l' = -q{j}_1 - 0.5 q{j}_2 + 0.2 q{j+1}_1 - c sin(q{j}_1) - d q{j}_1 q{j}_2**2 + u{j} + w{j}

(linear coupling to the next chain, two nonlinearities).  x1 = every state but
the chain tops, x2 = the chain tops, so (A11, A12) is a set of chains
(controllable) and B = I.  F = 1 on the last x1 state of each chain makes
A11 - A12 F triangular with eigenvalues -1 and -2; Q = I.  (Undamped integrator
chains with F from (s + 1)^k give companion matrices whose Lyapunov equation (3)
is too ill-conditioned at n = 15 for the 1e-9 residual check: relative residual
4.8e-9, measured.)

A chain of length 1 has no x1 part; n - m >= 1 is needed for a design, so
(n, m) = (3, 3) is not a plant of form (1)-(2) with x1 non-empty.
"""

from __future__ import annotations


def chain_lengths(n: int, m: int) -> list[int]:
    base, extra = divmod(n, m)
    return [base + (1 if j < extra else 0) for j in range(m)]


def chain_spec(n: int, m: int, *, t_final: float = 1.0, dt: float = 1e-3) -> str:
    """TOML text of the (n, m) chain plant with the adaptive law."""
    if not 1 <= m < n:
        raise ValueError(f"need 1 <= m < n, found n = {n}, m = {m}")
    lengths = chain_lengths(n, m)
    chains = [[f"q{j + 1}_{i + 1}" for i in range(lj)] for j, lj in enumerate(lengths)]
    x1 = [s for ch in chains for s in ch[:-1]]
    x2 = [ch[-1] for ch in chains]
    states = x1 + x2
    dyn = {}
    for j, ch in enumerate(chains):
        for i in range(len(ch) - 1):
            dyn[ch[i]] = f"-{ch[i]} + {ch[i + 1]}"
        first, second = ch[0], ch[1] if len(ch) > 1 else ch[0]
        nxt = chains[(j + 1) % m][0]
        coupling = f" + 0.2*{nxt}" if m > 1 else ""
        dyn[ch[-1]] = (
            f"-{first} - 0.5*{second}{coupling} - c*sin({first}) - d*{first}*{second}**2 + u{j + 1} + w{j + 1}"
        )
    r = n - m
    F = [[0.0] * r for _ in range(m)]
    for j, ch in enumerate(chains):
        if len(ch) > 1:
            F[j][x1.index(ch[-2])] = 1.0
    Q = [[1.0 if a == b else 0.0 for b in range(r)] for a in range(r)]

    def mat(M: list[list[float]]) -> str:
        return "[" + ", ".join("[" + ", ".join(repr(v) for v in row) + "]" for row in M) + "]"

    x0 = [0.3 if s.endswith("_1") else 0.0 for s in states]
    lines = [
        f'name = "chain_n{n}_m{m}"',
        "",
        "[plant]",
        "states = [" + ", ".join(f'"{s}"' for s in states) + "]",
        "inputs = [" + ", ".join(f'"u{j + 1}"' for j in range(m)) + "]",
        "disturbances = [" + ", ".join(f'"w{j + 1}"' for j in range(m)) + "]",
        "parameters = { c = 0.1, d = 0.05 }",
        "dynamics = [" + ", ".join(f'"{dyn[s]}"' for s in states) + "]",
        "",
        "[controller]",
        'law = "adaptive"',
        f"F = {mat(F)}",
        f"Q = {mat(Q)}",
        "gamma = [" + ", ".join("0.1" for _ in range(m)) + "]",
        "omega = 0.1",
        "exponent = [5, 3]",
        "mu = 20",
        "v = 0.2",
        "epsilon = 0.3",
        "Gamma = 0.3",
        "va0 = 0.2",
        "switch_fraction = 0.5",
        'guard = "readapt"',
        "",
        "[scenario.nominal]",
        f"t_final = {t_final!r}",
        f"dt = {dt!r}",
        "x0 = [" + ", ".join(repr(v) for v in x0) + "]",
        "disturbance = [" + ", ".join(f'"0.1*sin({j + 1}*t)"' for j in range(m)) + "]",
        "",
    ]
    return "\n".join(lines)
