"""What tests and benchmarks use, built offline and in-process: a deterministic fake simulator (``fake_sim.py``), a
scripted OpenAI-compatible server on 127.0.0.1 (``stub_server.py``), hand-made episodes (``episodes.py``) and a
tiny random Qwen2.5-VL checkpoint (``tiny_qwen.py``).

Nothing in the library imports this package. It may import any layer below the CLI (the stub server answers with
the scripted oracle); each helper imports its heavy dependencies when called.
"""

from rmdata.testing.tiny_qwen import build_tiny_qwen25vl

__all__ = ["build_tiny_qwen25vl"]
