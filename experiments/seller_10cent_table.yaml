# @package _global_
# The explicit table's side of the 10-cent seller (seller_10cent.yaml): 1,002,001 entries,
# the same 108,000 uniform experiences and seeds.
#
#   mpq run -m experiment=seller_10cent_table   # 10 seeds
defaults:
  - override /env: seller
  - override /approx: table
  - override /logger: "off"

env:
  price_step: 0.1
agent:
  experiences: 108000

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 6  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - seed=0
    - agent.experiences=600

hydra:
  sweeper:
    params:
      seed: range(10)
