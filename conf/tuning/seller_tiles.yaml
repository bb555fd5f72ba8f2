# @package _global_
# env=seller approx=tiles: tiles 4 price steps wide (25 over the 100-dollar range). Eight
# tiles would be 12.5 dollars wide, too coarse for a reward that turns on undercutting by
# one step (D47: fraction of the DP best 0.35 against 0.69 for 25, seeds 0-2, uniform).
approx:
  tiles: 25
