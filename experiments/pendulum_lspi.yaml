# @package _global_
# Thesis 4.2.3, LSPI's side: the pendulum's three experiments learned by LSPI with the
# thesis's sample counts (conf/tuning/pendulum_lspi.yaml: 1,902,621 / 183,618 / 648
# random-action samples, fitted once, judged once on the same 10 evaluation episodes as
# Moving Prototypes). Two seeds: the big run collects and fits 1.9 million samples.
#
#   mpq run -m experiment=pendulum_lspi     # 3 presets x 2 seeds
defaults:
  - override /env: pendulum
  - override /approx: lspi

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 38  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - env.preset=small
    - seed=0
    - protocol.eval_episodes=2
    - protocol.eval_cap=100

hydra:
  sweeper:
    params:
      env.preset: big,medium,small
      seed: range(2)
