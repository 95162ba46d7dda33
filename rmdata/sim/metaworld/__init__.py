"""MetaWorld (MuJoCo, CPU): ``adapter.py`` (``MetaWorldSim``), ``spec.py`` (what a task is: env, parts, success),
``stack.py`` with ``assets/`` (rmdata's stacking task on MetaWorld's arm and table), and ``tasks.py`` (the registry
entries, under the paper's two camera views).

May import: ``rmdata.sim``'s seam, rendering and parts modules, and the core; never
``rmdata.sim.maniskill``.
"""
