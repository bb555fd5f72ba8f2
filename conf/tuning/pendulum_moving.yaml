# @package _global_
# env=pendulum approx=moving: the pendulum's Moving Prototypes setting (issue 25,
# docs/decisions.md D52), one setting for the big, medium and small experiments and every
# budget. A leaf ruptures on its third update above the breaking threshold (the first two
# move its corners by the convex rule), and leaves merge within 1% of the range of values
# written instead of 3%: one failure's error no longer splits a leaf, so the tree holds a
# median 224.5 / 174.5 / 145.5 tuples when it balances (big / medium / small, seeds 0-39)
# instead of 401, and balances after a median 756 / 540 / 324 experiences (864 / 756 / 648).
approx:
  rupture_evidence: 3
  merging_threshold: 0.01
