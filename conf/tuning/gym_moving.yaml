# @package _global_
# env=gym approx=moving: Moving Prototypes on the gymnasium adapter (issue 25,
# docs/decisions.md D52) takes the pendulum's setting: a leaf ruptures on its third update
# above the breaking threshold and leaves merge within 1% of the range of values written.
# MountainCar-v0 (experiments/mountain_car.yaml, seeds 0-9): median final return -133.4
# against -140.4 with the learner's defaults; tile coding gets -127.1.
approx:
  rupture_evidence: 3
  merging_threshold: 0.01
