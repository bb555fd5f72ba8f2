defaults:
  - /schema/env/worm@_here_
  - _self_
