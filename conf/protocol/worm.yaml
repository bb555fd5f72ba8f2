defaults:
  - /schema/protocol/worm@_here_
  - _self_
