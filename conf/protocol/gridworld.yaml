defaults:
  - /schema/protocol/gridworld@_here_
  - _self_
