"""Simulators behind one seam.

``simulator.py`` is the seam (``Simulator``, ``Observation``, ``Rewindable``, ``deproject``, ``encode_image``);
``parts.py`` what both adapters do with a part's pixels (is it partly occluded; its axes tracked across rounds);
``rendering.py`` picks and diagnoses the rendering backends (Vulkan for SAPIEN, EGL/OSMesa for MuJoCo) and
``doctor.py`` checks them; ``tasks.py`` is the task registry (``TASKS``, ``get_task``) over ``entry.py``'s
``TaskEntry``. One sub-package per simulator: ``maniskill/`` and ``metaworld/``, which never import each other.

May import: the scene geometry, the dialogue grammar and the records. Never collect, format, or anything above
(import-linter's contracts in pyproject.toml). Importing the registry imports no simulator; a task's ``make`` does.
"""
