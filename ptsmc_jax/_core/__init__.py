"""The lowest layer: input checks, shared type aliases and the command line's names (importable without JAX)."""
