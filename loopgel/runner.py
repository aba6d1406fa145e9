"""``loopgel run``: load a scene, dispatch to a solver, return its result dict."""

from __future__ import annotations

from loopgel.scene import load_scene


def run_scene(path, solver: str, out, refine=None, degree=None, mode=None, resume=False, progress=True) -> dict:
    scene = load_scene(path)
    if solver == "glsm":
        from glsm.run import run

        return run(scene, out, mode=mode, resume=resume, progress=progress)
    from fem.run import run as fem_run

    return fem_run(scene, out, refine=refine, degree=degree, resume=resume, progress=progress)
