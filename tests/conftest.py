"""Test configuration, after diffrax's ``test/conftest.py``.

float64 is enabled at import time, before any test module builds an equinox module: the gains
are converted to the default float dtype when a module is constructed, and the comparisons
against closed forms (Lemma 1, on the Theory page docs/theory.md) need double precision.

The suite runs with strict dtype promotion, so that an implicit promotion between float32 and
float64 (or from an integer to a float) inside the package is an error rather than a silent
change of precision.
"""

import os

import jax
import jax.random as jr
import pytest

# The command line turns JAX's persistent compilation cache on (in the user's cache folder):
# not in the tests, which run it in this process and in processes they start.
os.environ["PTSMC_JAX_CACHE_DIR"] = "off"

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


class _KeyGenerator:
    """Hands out a fresh PRNG key per call, deterministically per test."""

    def __init__(self, seed: int):
        self._key = jr.key(seed)

    def __call__(self):
        self._key, key = jr.split(self._key)
        return key


@pytest.fixture
def getkey():
    """``getkey()`` returns a new key each call; the sequence is the same in every test."""
    return _KeyGenerator(5678)
