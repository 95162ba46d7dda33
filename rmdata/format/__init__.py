"""Episode files: the MCAP store (``store.py``: write atomically, read, validate, summarise) and the Foxglove
messages it and the live view share (``foxglove_msgs.py``). Exports to other formats come here.

May import: the core only. Never the simulators or the loop: a reader must not need a simulator.
"""
