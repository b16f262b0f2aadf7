"""The ``ptsmc`` sub-commands, one module each (imported lazily by ``ptsmc_jax.cli``)."""

from typing import TYPE_CHECKING

from .._core import lazy_attributes

if TYPE_CHECKING:  # loaded on first use: importing the face imports no sub-command's module
    from ._tune import (
        ADVERSARIAL_DEFAULTS as ADVERSARIAL_DEFAULTS,
        TUNE_DEFAULTS as TUNE_DEFAULTS,
        restrict_cpus as restrict_cpus,
    )

__getattr__ = lazy_attributes(__name__, __file__)
