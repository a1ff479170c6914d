"""Which painter draws: MuJoCo's offscreen renderer when an OpenGL backend loads, else matplotlib.

    select_backend("auto")   # "mujoco" or "matplotlib"

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported (``egl``
renders headless; ``glfw``, the default, needs a display). :func:`select_backend` probes
it once per process by rendering an 8 x 8 image; ``bench render`` sets ``MUJOCO_GL=egl``
on a Linux machine without ``DISPLAY`` when the variable is unset and mujoco is not yet
imported (:func:`prefer_headless_gl`).
"""
from __future__ import annotations

import functools
import os
import sys

from dgtr.errors import UsageError

__all__ = ["BACKENDS", "select_backend", "mujoco_gl_error", "prefer_headless_gl", "make_painter"]

BACKENDS = ("auto", "mujoco", "matplotlib")


def prefer_headless_gl() -> None:
    """Set ``MUJOCO_GL=egl`` when unset, on Linux with no display, before mujoco loads."""
    if "MUJOCO_GL" not in os.environ and sys.platform.startswith("linux") and not os.environ.get("DISPLAY") \
            and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = "egl"


@functools.cache
def mujoco_gl_error() -> str | None:
    """``None`` when MuJoCo can render offscreen in this process, else why not (one line)."""
    try:
        import mujoco

        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
        r = mujoco.Renderer(m, 8, 8)
        try:
            r.render()
        finally:
            r.close()
    except Exception as e:  # any failure to load or use GL means: no MuJoCo rendering here
        return f"{type(e).__name__}: {' '.join(str(e).split())[:200]} (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r})"
    return None


def select_backend(requested: str = "auto") -> str:
    """``"mujoco"`` or ``"matplotlib"``: ``requested`` itself, or for ``"auto"`` MuJoCo when
    it can render here (:func:`mujoco_gl_error`). Asking for ``"mujoco"`` where it cannot
    render raises :class:`~dgtr.errors.UsageError` saying why."""
    if requested not in BACKENDS:
        raise UsageError(f"backend {requested!r}: expected one of {', '.join(BACKENDS)}")
    if requested == "matplotlib":
        return requested
    err = mujoco_gl_error()
    if err is None:
        return "mujoco"
    if requested == "mujoco":
        raise UsageError(f"backend mujoco: MuJoCo cannot render here ({err}); try MUJOCO_GL=egl, "
                         "or --backend matplotlib")
    return "matplotlib"


def make_painter(backend: str, *, obj, scale: float, protocol, size: int, scene=None, hand=None):
    """A painter (:mod:`bench.render.painters`) for ``obj`` at ``scale``; ``backend`` as
    :func:`select_backend` returns it. ``scene``: a compiled hold-test scene to draw on
    (built from ``protocol`` when ``None``; MuJoCo only)."""
    from bench.render.painters import MeshPainter, MujocoPainter

    if backend == "mujoco":
        if scene is None:
            from sim_eval.physics.scene import build_scene

            scene = build_scene(obj.scaled_pieces(scale), scale=scale, protocol=protocol)
        return MujocoPainter(scene, size=size)
    if backend == "matplotlib":
        return MeshPainter(obj, scale=scale, size=size, hand=hand)
    raise UsageError(f"backend {backend!r}: expected mujoco or matplotlib")
