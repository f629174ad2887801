"""Shared test set-up: pytest rewrites the assertions of the shared helpers in ``tests.support``
(as it does in test modules), so a failed check there reports its values too."""

import pytest

pytest.register_assert_rewrite("tests.support")
