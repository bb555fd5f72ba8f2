# @package _global_
# The seller at 10-cent prices (thesis 4.1.6): 1,001 prices, so the explicit table would hold
# 1,002,001 entries, where Moving Prototypes is given N = 1,000 prototypes. 108,000 uniform
# experiences (ten times Table 4.1's, about one per ten grid points), each policy judged over
# 300 steps from a competitor price of 100 against the DP optimum on the 10-cent model. The
# table beside it is seller_10cent_table.yaml, on the same seeds and experiences; mpq report
# sets the two side by side (docs/decisions.md D52).
#
#   mpq run -m experiment=seller_10cent     # 10 seeds, about 15 s on 2 cores
defaults:
  - override /env: seller
  - override /approx: moving
  # the report reads summaries only: a log of 108,000 experiences a run is not needed
  - override /logger: "off"

env:
  price_step: 0.1
agent:
  experiences: 108000
approx:
  capacity: 1000

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 22  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - seed=0
    - agent.experiences=600
    - approx.capacity=100

hydra:
  sweeper:
    params:
      seed: range(10)
