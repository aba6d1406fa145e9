"""The runner layer: the solver registry, run folders (lock, atomic file sets), progress lines,
MPI rank handling. Imports the solvers only through the registry."""
