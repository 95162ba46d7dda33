"""ManiSkill3 (SAPIEN, CPU): ``adapter.py`` (``ManiSkillSim``: reset, one frame per round, parts from the segmented
depth cloud, absolute end-effector moves), the procedural table scenes (``scene_kit.py`` shared by ``scenes.py``
and ``drawer.py``), ``simpler.py`` (the SIMPLER real-to-sim variant), and ``tasks.py`` (the registry entries: the
paper's seven tasks and two of ManiSkill's own).

May import: ``rmdata.sim``'s seam, rendering and parts modules, and the core; never
``rmdata.sim.metaworld``.
"""
