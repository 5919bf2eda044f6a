"""The explicit hybrid MPC of the paper: PWA model, mpQP, the explicit law and its look-up."""

__all__ = [
    "automaton",
    "bench",
    "bench_explicit",
    "controller",
    "explicit",
    "lookup_kernel",
    "mpc",
    "mpqp",
    "obstacle",
    "parametric",
    "pwa",
    "search_tree",
    "tables",
    "terminal_set",
]
