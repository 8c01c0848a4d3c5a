"""evoworld-build: builds, audits, publishes and scores EvoWorld-Bench."""

__version__ = "0.1.0"
