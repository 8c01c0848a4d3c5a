"""Validity and leakage audits over built shards (one module per family, one runner).

- :mod:`audits.inputs`: loads a build folder or a release (+ private bundle) once.
- :mod:`audits.validity`, :mod:`audits.leakage`, :mod:`audits.statistics`: the checks,
  each a function ``AuditInputs -> list[audit_result row]`` registered in ``CHECKS``.
- :mod:`audits.runner`: runs them, summarises, writes the audit manifest.
- :mod:`audits.review`: the human spot-check packet and its review log.
- :mod:`audits.seed_leak`, :mod:`audits.behaviour`: seed scan and household behaviour audits.
"""
