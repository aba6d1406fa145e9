"""The shared core: parameters, the numpy law, the analytic solutions, the scene format, the
solver contract. The bottom layer: imports no solver, never dolfinx."""
