"""The gel lattice spring model (gLSM) of section II.B of the paper; see docs/glsm.md.

``glsm.run.run`` writes a scene's results; ``glsm.run.solve_scene`` (= ``glsm.protocol.
solve_scene``) returns (lattice, x, p_U, record) for the cross-check.
"""
