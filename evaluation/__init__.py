"""Metrics, property suites and reports (installed as ``dicc.evaluation``)."""
