# @package _global_
# Thesis Table 4.2 and the batch variants of section 4.1.5: the seller's batch learner with
# smaller batches and more iterations, under both stopping conventions (approx.min_samples
# 2: split down to single cases, the thesis's main runs; 6: stop at 5 or fewer cases,
# Sridharan and Tesauro's). Batch sizes 441 / 2,601 / 10,201 with 46 / 10 / 10 extra
# iterations (the table's rows), 10,201 with none (Table 4.1's batch run) and 10,201 with 5
# (about 6 x the experiences: the text's long run). Each run feeds
# batch_size x (1 + extra_iterations) experiences, drawn uniformly (table4_2_grid.yaml has
# the grid batches). The reference, the explicit table, is the seller table runs on
# price_sweep the report finds under its directory (table4_1 has them), or every seller
# table run there when none is on price_sweep.
#
#   mpq run -m experiment=table4_2          # 5 settings x 2 conventions x 10 seeds
defaults:
  - override /env: seller
  - override /approx: batch

# evaluate at every batch boundary (the runner rounds eval_every up to whole batches), for
# the learning curves; an evaluation there fits nothing early, so the runs are unchanged
protocol:
  eval_every: 1

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 167  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - "+batch_setting=b441_x46"
    - approx.extra_iterations=1
    - approx.sweeps=2
    - "approx.min_samples=2,6"
    - "seed=0,1"

hydra:
  sweeper:
    params:
      +batch_setting: b441_x46,b2601_x10,b10201_x10,b10201_x0,b10201_x5
      approx.min_samples: 2,6
      seed: range(10)
