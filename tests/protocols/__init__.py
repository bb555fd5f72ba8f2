"""Tests of the protocols (a package, so they share ``fakes``)."""
