# @package _global_
# env=worm approx=tiles: ten tiles over the ten heading bins (0.9 of a bin wide). No two bins
# then share a tile, so tile coding learns exactly what the explicit table learns (the same
# speeds to the last digit, seeds 0-2), with eight weights per cell. The default 8 tiles
# generalise between neighbouring bins and swim slower (D47: 0.191 against 0.266, seeds
# 0-2).
approx:
  tiles: 10
