"""loopgel: polymer gels patterned with loops (shared core; never imports dolfinx)."""

__version__ = "0.1.0"
