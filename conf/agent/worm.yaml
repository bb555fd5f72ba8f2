defaults:
  - /schema/agent/agent@_here_
  - _self_
# On-line epsilon-greedy with epsilon = 0.1 throughout (thesis 4.3).
alpha: 0.5
gamma: 0.7
exploration:
  kind: epsilon_greedy
  epsilon: 0.1
