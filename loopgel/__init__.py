"""loopgel: polymer gels patterned with loops (shared core; never imports dolfinx)."""

__version__ = "0.1.0"


def load_result(folder):  # noqa: ANN001, ANN201 - see loopgel.core.results.load_result
    """A ``loopgel run`` folder read back (:func:`loopgel.core.results.load_result`)."""
    # lazy: start-up time (``import loopgel`` stays light; the results module loads numpy)
    from loopgel.core.results import load_result as _load

    return _load(folder)
