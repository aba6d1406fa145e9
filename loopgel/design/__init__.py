"""Inverse design of loop patterns (docs/design.md): from a target shape to the loop fraction per
element that makes it, with adjoint gradients from both solvers (``glsm.adjoint``,
``fem.adjoint``), above the solvers like ``compare``.

Modules: ``spec`` (the design file), ``objectives`` (targets and their gradients), ``filter``
(density filter, projection), ``forward`` (the forward models and the fold check), ``optimize``
(L-BFGS-B with continuation), ``scene_out`` (the binary design as a scene), ``report``, ``run``
(``loopgel design``)."""
