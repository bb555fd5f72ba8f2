defaults:
  - /schema/agent/agent@_here_
  - _self_
# The thesis gives no alpha or gamma for the pendulum; see docs/decisions.md (runner).
alpha: 1.0
gamma: 0.95
