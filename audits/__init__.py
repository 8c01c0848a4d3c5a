"""Validity and leakage audits over built shards (one module per family, one runner)."""
