# @package _global_
# The explicit table's level for the capacity study (capacity.yaml): the seller under the
# same two protocols and seeds.
#
#   mpq run -m experiment=capacity_table    # 2 samplings x 10 seeds
defaults:
  - override /env: seller
  - override /approx: table

logger:
  every: 10

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 7  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - seed=0
    - agent.experiences=300

hydra:
  sweeper:
    params:
      protocol.sampling: uniform,price_sweep
      seed: range(10)
