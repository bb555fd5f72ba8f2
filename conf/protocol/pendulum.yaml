defaults:
  - /schema/protocol/pendulum@_here_
  - _self_
