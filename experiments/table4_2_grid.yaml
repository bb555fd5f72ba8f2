# @package _global_
# Thesis Table 4.2 on grid batches (docs/decisions.md D43): experiments/table4_2.yaml's
# batch settings and stopping conventions, each batch the grid of every k-th price that its
# size gives (441 -> every 5th, 2,601 -> every 2nd, 10,201 -> every price), refitted on
# each extra iteration (grid) or moved up one price per iteration (grid_shifted). Both are
# deterministic (expected rewards, and the batch learner draws nothing), so one seed is
# exact. The report puts these rows beside table4_2's uniform ones.
#
#   mpq run -m experiment=table4_2_grid     # 5 settings x 2 conventions x 2 protocols
defaults:
  - override /env: seller
  - override /approx: batch

# evaluate at every batch boundary, as experiments/table4_2.yaml does
protocol:
  eval_every: 1

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 36  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - "+batch_setting=b441_x46"
    - approx.extra_iterations=1
    - approx.sweeps=2
    - "approx.min_samples=2,6"

hydra:
  sweeper:
    params:
      +batch_setting: b441_x46,b2601_x10,b10201_x10,b10201_x0,b10201_x5
      approx.min_samples: 2,6
      protocol.sampling: grid,grid_shifted
      seed: 0
