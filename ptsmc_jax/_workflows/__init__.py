"""Workflows: sweep, tuning and the worst-case search."""
