"""The gLSM's domain error, below the model and its compiled kernels (both raise it)."""


class InvalidState(ArithmeticError):
    """A configuration outside the model's domain (phi >= 1, an inverted element, a
    chain past full extension): the solvers cut the step that led there."""
