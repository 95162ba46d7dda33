"""Object-part segmentation by support-query matching (the paper's Sec. 3.4): what a real camera uses in place of the
simulator's segmentation to find the parts of the scene table.

The support database (the paper's DB: part description → support images with binary masks):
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

The segmenter itself: ``network.py`` (``Segm``: pruning, symmetric correlation, the refiner) over ``backbones.py``
(EfficientNet-Lite0 with its shipped ImageNet weights, ResNet-50/101, Swin-B); ``checkpoint.py`` stores the trained
heads (safetensors, never pickle); ``train.py`` trains them episodically on a database, ``segmenter.py`` puts a
network and a database together (``Segmenter.predict(rgb, "drawer handle")``), ``evaluate.py`` scores it on the
held-out scenes. The real-camera path: ``rgbd_io.py`` reads RGB-D files and ROS bags, ``rgbd.py`` turns a frame and
masks into the scene table. ``defaults.py`` holds the constants the CLI shows (bundled paths, RealSense topics).

May import: ``rmdata.collect``, ``rmdata.sim``, ``rmdata.format`` and the core. Never ``rmdata.train`` (a sibling
layer) or the CLI (import-linter's contracts in pyproject.toml).
"""
