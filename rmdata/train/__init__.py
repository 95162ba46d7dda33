"""Measuring and training policies on the dialogues: the evaluation harness (``eval``, ``report``), the SFT recipe
(``sft``) with its recipe files (``recipe``, ``recipes/``) and the paper's per-turn loss averaging (``losses``); the
GRPO recipe comes here too."""
