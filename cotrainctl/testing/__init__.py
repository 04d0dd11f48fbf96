"""Test support, shipped for the tests of cotrainctl and of users' own plugins.

Nothing in the product imports this package; it depends on no test framework (the suites are
plain functions that raise ``AssertionError``), so it works from pytest or any other runner.

* :mod:`cotrainctl.testing.kinds` — test-only task kinds (``noop``, ``steps``, ``fsteps``) for
  runners, stores and the scheduler; ``COTRAINCTL_PLUGINS=cotrainctl.testing.kinds``.
* :mod:`cotrainctl.testing.conformance.runner` — the checks every runner must pass.
* :mod:`cotrainctl.testing.conformance.store` — the checks every store database must pass.
* :mod:`cotrainctl.testing.datasets` — synthetic pushing-like episode stores (no simulator).
* :mod:`cotrainctl.testing.sweeps` — a synthetic sweep's results for building reports
  (``python -m cotrainctl.testing.sweeps OUT_DIR`` writes a preview report).
"""
