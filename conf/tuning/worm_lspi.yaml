# @package _global_
# env=worm approx=lspi: a basis that fits this problem's state (LSPI's default, "pendulum",
# needs the pendulum's 2-D state). Override with approx.basis=... as usual.
approx:
  basis: tabular
