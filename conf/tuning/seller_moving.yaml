# @package _global_
# env=seller approx=moving: the seller's Moving Prototypes setting (issue 25, docs/decisions.md
# D52), one setting for every seller protocol, seed and budget. It adds three switches to the
# learner's defaults:
# - fallback: counts. A corner that is not at the update's point moves by w / c of the error,
#   c being the interpolation weight of the updates it has taken (1 at its own point), so a
#   prototype averages its samples instead of following the last one near it. Seller uniform,
#   N = 400: collapses (fraction of the DP best below 0.5) on 2 of 300 unseen seeds instead
#   of 18; mean 0.883 against 0.835 on seeds 0-99.
# - make_room: global. A rupture that does not fit merges the cheapest pairs anywhere in the
#   tree while each costs less than the update gains (price_sweep 0.16 -> 0.81).
# - rupture_evidence: 2 with merging_threshold 0.01 (D40): a leaf ruptures on its second
#   large error, the first moving it by the convex rule.
# What these cost on the other problems (the pendulum holds 401 prototypes with counts; the
# worm swims 0.89 and 0.81 of the best gait instead of 0.95) is why they are the seller's
# own: D52.
approx:
  fallback: counts
  make_room: global
  rupture_evidence: 2
  merging_threshold: 0.01
