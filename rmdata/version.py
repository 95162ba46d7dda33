"""rmdata's version, in a module of its own so that every layer can read it without importing the package root (whose
lazy re-exports reach up into the store)."""

__version__ = "0.1.0"
