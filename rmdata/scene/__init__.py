"""The scene's geometry: a part's box from its visible points, and the pose algebra of the axis representation.

``fit.py`` is the box fit (``part_from_points``: PCA, the faces the points lie on, round parts completed; the axis
and sign conventions), ``pose.py`` the paper's rotation formula and the gripper frame, quaternions, Euler angles and
angles between directions.

May import: the records and errors only. Everything that reads a scene (simulators, the segmenter's RGB-D path, the
dialogue's representations) imports it; it imports none of them.
"""
