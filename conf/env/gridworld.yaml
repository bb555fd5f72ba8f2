defaults:
  - /schema/env/gridworld@_here_
  - _self_
