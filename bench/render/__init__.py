"""Pictures of a finished run's grasps: ``bench render`` (:mod:`bench.commands.render`).

- :mod:`~bench.render.outcome`: a ``grasps.csv`` row -> tile label and colour (:func:`outcome_of`).
- :mod:`~bench.render.run_folder`: the run folder's grasps, rows, objects and protocol.
- :mod:`~bench.render.view`: the camera per grasp. :mod:`~bench.render.painters`: MuJoCo
  or matplotlib drawing of one state. :mod:`~bench.render.backends`: which one (:func:`select_backend`).
- :mod:`~bench.render.grid`: one grid per (method, object) (:func:`render_grid`).
- :mod:`~bench.render.rollout`: one grasp's six-direction hold as frames (:func:`render_rollout`).
"""
from bench.render.backends import select_backend
from bench.render.grid import render_grid
from bench.render.outcome import outcome_of

__all__ = ["outcome_of", "render_grid", "select_backend"]
