"""The Annotator seam (``base.py``: ``hint(round) -> hint | None``, and the interactive protocol: ``RoundView``,
``Command``, ``EpisodeDropped``) and its registry (``registry.py``): scripted (``scripted.py``), replay
(``replay.py``), a person at the terminal (``terminal.py``, with the Foxglove ``live_view.py``), or none.

May import: ``rmdata.format``'s Foxglove messages (the live view) and the core. Never the teachers or the loop.
"""
