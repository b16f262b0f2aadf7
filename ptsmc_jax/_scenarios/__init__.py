"""Scenarios: initial-state samplers, leaf paths and parameter samplers."""
