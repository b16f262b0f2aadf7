"""The ``ptsmc`` sub-commands, one module each (imported lazily by ``ptsmc_jax.cli``)."""
