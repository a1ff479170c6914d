"""What every grasp method is built on, below both DGTR (:mod:`dgtr.model`) and the
baselines (:mod:`baselines`), one concept per file:

- ``method.py``: :class:`GraspMethod` and :class:`Observation` -- the interface ``bench
  run`` calls.
- ``registry.py``: methods found by name (``register``, entry points, ``module:Class``,
  ``file:PATH``); a method's name is written once, where it is registered.
- ``adapter.py``: :class:`LearnedMethod` -- the one adapter of every learned method
  (checkpoint, device, clouds, seeding).
- ``trainer.py``: :class:`Trainer` -- the one trainer. ``recipe.py``: a method trains
  as a :class:`Recipe` whose stages are data (:class:`Stage`).
- ``config.py``: the ``[model]``/``[train]``/``[loss]`` TOML config of a run.
- ``checkpoint.py``: the checkpoint folder format (JSON + tensors, no pickled code).
- ``pointnet2.py``, ``blocks.py``: the shared network blocks (PointNet++, ``mlp``).
"""
