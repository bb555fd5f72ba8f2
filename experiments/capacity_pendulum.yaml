# @package _global_
# Issue 10's capacity study, the pendulum: Moving Prototypes on the three experiments with N
# from 100 to 4,000 prototypes, 10 seeds each, judged like thesis 4.2.3 (rounds of 108
# random-action experiences until all 10 noisy evaluation episodes reach 3,000 steps).
#
#   mpq run -m experiment=capacity_pendulum # 3 presets x 5 capacities x 10 seeds
defaults:
  - override /env: pendulum
  - override /approx: moving

logger:
  every: 10

# what mpq reproduce does with this file (mpq run reads none of it)
reproduce:
  include: true
  cost: 48  # its sweep's wall time in a full reproduce, 2 cores (s, D71)
  quick:
    - env.preset=small
    - "approx.capacity=20,100"
    - seed=0
    - agent.experiences=216
    - protocol.eval_episodes=2
    - protocol.eval_cap=100

hydra:
  sweeper:
    params:
      env.preset: big,medium,small
      approx.capacity: 100,200,400,1600,4000
      seed: range(10)
