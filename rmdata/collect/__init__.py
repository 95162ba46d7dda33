"""Collection: the loop that turns a simulator, a teacher and an annotator into episode files.

``collector.py`` (``run_collect``: plans the seeds, picks an executor, gathers the results) sits over the executor
seam (``executor.py``: ``InProcessExecutor``; ``pool.py``: ``ProcessPoolExecutor`` with ``cpu_slots.py``), which
runs one episode at a time (``episode.py``: ``run_episode``) with the seams ``config.py`` builds, and reports in
``summary.py``'s records. ``teachers/`` and ``annotators/`` are the two seams the loop talks to, one registry each
(``registry.py``: the one lookup both use, with an error naming the choices).
``replay.py`` (``replay_episode``) runs a recorded episode's goals again, the loop's simulator calls without its
teacher and annotator, to check it reproduces or to re-render its frames; it imports nothing else of this package.
``rewrite.py`` turns a typed hint into the model's own self-talk through an OpenAI-compatible server
(``--fold-rewrite``), and ``refold.py`` (``refold_dataset``) folds an existing dataset's dialogues again into new
files, rewriting its typed hints when given a rewriter.

May import: ``rmdata.sim``, ``rmdata.format`` and the core. Work flows down (collector → executors → episode →
seams), results flow back up; nothing here imports a module above it (import-linter's contracts).
"""
