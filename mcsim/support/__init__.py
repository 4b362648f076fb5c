"""Support: what every layer uses and that knows no physics - errors and result codes, the
output policy and file digests, memory and disk budgets, signals, the pinned BLAS, confidence
intervals, figures, the compiled Hermite weights and the kernel cache folder."""
