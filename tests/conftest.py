"""Shared fixtures: the default parameters and memoised designs."""

from __future__ import annotations

import pytest

from codegen import params as P


@pytest.fixture(scope="session")
def default_params() -> P.Params:
    return P.load(None)
