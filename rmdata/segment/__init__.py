"""Object-part segmentation by support-query matching (the paper's Sec. 3.4): what a real camera uses in place of the
simulator's segmentation to find the parts of the scene table.

So far, the support database (the paper's DB: part description → support images with binary masks):
``database.py`` holds its records (``SupportPair``, ``PartEntry``, ``SupportDatabase``), reads and validates it
(``load_database``, ``validate_database``) and adds pairs crash-safely (``add_pair``, ``add_pair_arrays``);
``retrieval.py`` finds the part a description names (``find_part``: the paper's ``naive_match`` or normalised
tokens with synonyms); ``images.py`` decodes, encodes and checks images and masks; ``text.py`` turns descriptions
into tokens and folder names. Pure numpy and opencv (imported lazily): no network, no model.

``build.py`` fills the database from the simulators (``build_database(BuildConfig)``): every named part of every task
and view over a range of seeds, cut out by the simulator's own segmentation (``Simulator.part_masks``), with
rule-based synonyms and a held-out split (``queries.json``: query seeds and held-out parts) for evaluation. It
imports the task registry (cheap); a simulator loads only when a task is made. ``build`` and ``retrieval`` never
import each other: what a real camera's segmenter reads must not pull the simulators in.

May import: ``rmdata.collect``, ``rmdata.sim``, ``rmdata.format`` and the core. Never ``rmdata.train`` (a sibling
layer) or the CLI (import-linter's contracts in pyproject.toml).
"""
