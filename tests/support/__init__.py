"""Shared test fakes and factories, imported by their full name (``tests.support.<module>``);
no test edits the import path.

``factories``      a paper-like site in Python, synthetic forecasts and plant states; a flex
                   envelope, DSO request/revocation bodies and a FlexService
``fakes``          in-memory port fakes: FakeHistorian, FakeDevice, FakeAudit, Controller
``cycle``          the production Cycle wired to those fakes (``make``, ``run``) and the
                   example-site fixture ``site``
``plans``          checks on an MPC plan (balance and limits) and the evening forecasts
``sims``           the example point maps for the sim servers; a sim behind a FaultProxy
``sql``            the SQL historian/audit fixtures (SQLite and PostgreSQL engines, mapping)
``mutations``      Hypothesis strategies of hostile values and document mutations (fuzz tests)
``killable_loop``  a daemon-like loop run as ``python -m tests.support.killable_loop`` (SIGKILL
                   test)
``browser``        headless chromium for the status page (skip locally, fail in CI when
                   missing) and ``tools/status_screenshot.py`` as a module

Assertions in these modules are rewritten by pytest (``tests/conftest.py``).
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository
