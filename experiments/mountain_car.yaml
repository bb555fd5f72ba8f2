# @package _global_
# MountainCar-v0 (gymnasium) through env=gym, the benchmark every tile-coding paper uses:
# tile coding as Sutton and Barto run it (8 tilings of 8 x 8 tiles, step 0.5/8, Q = 0 so
# optimistic, greedy; Reinforcement Learning: An Introduction, 2nd ed., ch. 10), Moving
# Prototypes and the explicit table on the same agent: greedy (epsilon 0), undiscounted
# (gamma 1), 100,000 experiences, the greedy policy judged every 10,000 on 5 episodes.
# Not a thesis experiment, so mpq reproduce leaves it out; mpq report draws the three
# learning curves side by side (learning_curves_gym_MountainCar-v0).
#
#   mpq run -m experiment=mountain_car      # 3 methods x 3 seeds, about 2 minutes
defaults:
  - override /env: gym

env:
  id: MountainCar-v0
protocol:
  eval_every: 10000
  eval_episodes: 5
agent:
  # the budget key (docs/decisions.md): agent.experiences=N on the command line replaces it
  experiences: 100000
  alpha: 0.5
  gamma: 1.0
  exploration:
    kind: epsilon_greedy
    epsilon: 0.0
    epsilon_end: null
    decay_experiences: 0

# what mpq reproduce does with this file (mpq run reads none of it): MountainCar is
# not a thesis experiment (docs/decisions.md D47), so a reproduce leaves it out;
# mpq reproduce --only mountain_car runs it, and --quick with it its quick version
reproduce:
  include: false
  cost: 120  # its sweep's wall time on 2 cores, from one seed's 16 s x 10 seeds (s, D71)
  quick:
    - seed=0
    - agent.experiences=2000
    - protocol.eval_every=1000
    - protocol.eval_episodes=1

hydra:
  sweeper:
    params:
      approx: tiles,moving,table
      seed: range(3)
