"""The ``loopgel`` command line: above the core (loopgel/), the solvers (glsm/, fem/) and compare/."""
