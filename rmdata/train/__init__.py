"""Measuring and training policies on the dialogues: the evaluation harness (``eval``, ``report``), the SFT recipe
(``sft``) with its recipe files (``recipe``, ``recipes/``), the paper's per-turn loss averaging (``losses``) and its
GRPO objective (``grpo_loss``: group advantages, the clipped ratio, the KL term); the GRPO rollout loop comes here
too."""
