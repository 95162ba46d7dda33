"""Measuring and training policies on the dialogues: the evaluation harness (``eval``, ``report``); the SFT and GRPO
recipes come here too."""
