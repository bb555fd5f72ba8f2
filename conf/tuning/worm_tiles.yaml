# @package _global_
# env=worm approx=tiles: ten tiles over the ten heading bins, so each tile is about one bin
# wide and the offsets share it with a neighbour (D47: speed 0.266 against 0.191 for the
# default 8, seeds 0-2).
approx:
  tiles: 10
