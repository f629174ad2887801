"""The test suite. A package so that the shared fakes import by their full name
(``from tests.support.cycle import make``) from the repository root (pytest's
``pythonpath = ["."]`` in pyproject.toml)."""
