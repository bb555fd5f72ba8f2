defaults:
  - /schema/agent/agent@_here_
  - _self_
# The thesis's worked example (2.2): alpha = 1, gamma = 0.5.
alpha: 1.0
gamma: 0.5
exploration:
  kind: epsilon_greedy
  epsilon: 0.2
