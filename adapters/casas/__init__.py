"""CASAS adapter (see README.md)."""
