# @package _global_
# Thesis Table 4.1 (sections 4.1.3-4.1.5): the seller against the myopic store, learned by
# the explicit table, the Sridharan-Tesauro batch regression trees (one batch of 10,201)
# and Moving Prototypes (capacity 400); 10,800 experiences (the batch learner takes its whole
# batch, 10,201), each policy judged over 300 steps from a competitor price of 100. The
# thesis does not say how it drew the experiences, so each method runs under three seller
# protocols (docs/decisions.md D33, D43): uniform draws over the (competitor price, own
# price) grid, price_sweep (every pair once, own price outer, then uniform draws) and one
# on-line trajectory. Tile coding (conf/tuning/seller_tiles.yaml), which the thesis did not
# run, is a fourth method beside them.
#
#   mpq run -m experiment=table4_1          # 4 methods x 3 protocols x 10 seeds
#   mpq report results/sweeps/<time>
defaults:
  - override /env: seller

# four snapshots along the way, for the Q heat maps of the report (thesis figure 3.8)
logger:
  snapshot_every: 2700

# ten evaluations along the way, for the learning curves (a batch learner is evaluated at
# its batch boundaries only: here once, at the end of its one batch)
protocol:
  eval_every: 1080

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 85  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - "seed=0,1"
    - agent.experiences=600

hydra:
  sweeper:
    params:
      approx: table,batch,moving,tiles
      protocol.sampling: uniform,price_sweep,online
      seed: range(10)
