"""Post-test reset audit: the report dict of one recorded run (analysis), its margins, its renderings.

    from replay import load
    from replay.audit import audit
    report = audit(load("sample_logs/seed/run.mcap"))      # the JSON contract (docs/audit-schema.md)

Modules: ``analysis`` (:func:`audit`), ``margins`` (decision margins with the kernel), ``command``
(the ``mrac-telemetry audit`` subcommand), ``html`` / ``markdown`` / ``compare`` (renderings).
"""


def audit(log, config=None, **kwargs):
    """The audit report of ``log`` (see :func:`replay.audit.analysis.audit`)."""
    from .analysis import audit as _audit

    return _audit(log, config, **kwargs)


__all__ = ["audit"]
