"""OPPORTUNITY adapter (see README.md)."""
