"""ARAS adapter (see README.md)."""
