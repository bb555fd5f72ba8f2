"""Environments of the thesis (seller, pendulum, worm, bridge grid world) and their models."""
