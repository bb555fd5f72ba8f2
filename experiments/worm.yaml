# @package _global_
# Thesis 4.3: the swimming worm learned on-line (epsilon-greedy, 25,000 steps) by Moving
# Prototypes and, for reference, the explicit table over the same 10 heading bins x 75
# gaits; judged every 2,500 steps on +x, and at the end also on -x (turning round first) and
# on the circle, against the best fixed gait per heading bin.
#
# Tile coding (conf/tuning/worm_tiles.yaml), which the thesis did not run, is a third method.
#
#   mpq run -m experiment=worm              # 3 methods x 3 seeds
defaults:
  - override /env: worm

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 45  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - seed=0
    - agent.experiences=200
    - protocol.eval_every=100
    - protocol.eval_steps=10
    - protocol.eval_headings=1
    - env.substeps_per_cycle=10
    - protocol.reference_cycles=1

hydra:
  sweeper:
    params:
      approx: moving,table,tiles
      seed: range(3)
