defaults:
  - /schema/env/pendulum@_here_
  - _self_
