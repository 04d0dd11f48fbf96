"""Conformance suites: the checks every runner (:mod:`.runner`) and every store database
(:mod:`.store`) must pass. Each module's ``CHECKS`` is a list of plain functions to parametrize
a test over."""
