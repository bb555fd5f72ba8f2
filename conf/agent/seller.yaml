defaults:
  - /schema/agent/agent@_here_
  - _self_
# Seller rewards are deterministic (expected buyers), so alpha = 1 takes each target whole;
# gamma = 0.7 is where DP on the model matches the thesis's table policy, docs/decisions.md D18.
alpha: 1.0
gamma: 0.7
