"""Tests of the approximators (a package, so tests can share the corridor)."""
