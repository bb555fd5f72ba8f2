# @package _global_
# Thesis 4.2.3: the inverted pendulum's three experiments (big / medium / small state
# spaces and failure angles) learned by Moving Prototypes: rounds of 108 random-action
# experiences until the greedy policy balances all 10 evaluation episodes for 3,000 steps.
# LSPI on the same three is pendulum_lspi (fewer seeds: its big run takes over a minute).
# Tile coding (8 tilings of 8 x 8 over the preset's ranges), which the thesis did not run,
# learns on the same rounds beside it.
#
#   mpq run -m experiment=pendulum          # 3 presets x 2 methods x 5 seeds
defaults:
  - override /env: pendulum

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 23  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - env.preset=small
    - "seed=0,1"
    - agent.experiences=216
    - protocol.eval_episodes=2
    - protocol.eval_cap=100

hydra:
  sweeper:
    params:
      env.preset: big,medium,small
      approx: moving,tiles
      seed: range(5)
