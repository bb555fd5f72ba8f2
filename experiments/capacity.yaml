# @package _global_
# Issue 10's capacity study, the seller: Moving Prototypes with N from 100 to 20,000
# prototypes, under uniform draws (the default protocol) and under price_sweep (every pair
# once, own price outer, then uniform draws), 10 seeds each; judged like Table 4.1. The
# explicit table's level on the same two protocols is capacity_table; the pendulum's side is
# capacity_pendulum. The report draws performance against prototypes held, with the
# table's level and the oracle's curve (Q* written into a tree and merged).
#
#   mpq run -m experiment=capacity          # 2 samplings x 8 capacities x 10 seeds
defaults:
  - override /env: seller
  - override /approx: moving

# the report reads summaries; every 10th experience is enough of a log for 160 runs
logger:
  every: 10

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 72  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - "approx.capacity=20,60"
    - "seed=0,1"
    - agent.experiences=300

hydra:
  sweeper:
    params:
      protocol.sampling: uniform,price_sweep
      approx.capacity: 100,200,400,800,1600,3200,6400,20000
      seed: range(10)
