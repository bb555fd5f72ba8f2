# @package _global_
# Thesis 4.2.3: the inverted pendulum's three experiments (big / medium / small state
# spaces and failure angles) learned by Moving Prototypes (rounds of 108 random-action
# experiences until the greedy policy balances all 10 evaluation episodes for 3,000 steps)
# and by LSPI with the thesis's sample counts (conf/tuning/pendulum_lspi.yaml: 1,902,621 /
# 183,618 / 648 samples, fitted once, judged once).
#
#   mpq run -m experiment=pendulum          # 3 presets x 2 methods x 5 seeds
defaults:
  - override /env: pendulum

hydra:
  sweeper:
    params:
      env.preset: big,medium,small
      approx: moving,lspi
      seed: range(5)
