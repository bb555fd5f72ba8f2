defaults:
  - /schema/agent/agent@_here_
  - _self_
alpha: 0.5
gamma: 0.99
exploration:
  kind: epsilon_greedy
  epsilon: 1.0
  epsilon_end: 0.05
  decay_experiences: 10000
