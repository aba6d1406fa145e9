"""The test process: the PyPI dolfinx wheels (dolfinx-solver-*, the pip route) must have
``dolfinx_solver`` imported before ``dolfinx`` (it loads their MPI); tests that only
``importorskip("dolfinx")`` then work on both stacks.  Debian's dolfinx has no such module.
The shared helpers are in tests/helpers.py (a module, imported: ``from helpers import solve``)."""

try:
    import dolfinx_solver  # noqa: F401
except ImportError:
    pass
