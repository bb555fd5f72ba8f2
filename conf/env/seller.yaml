defaults:
  - /schema/env/seller@_here_
  - _self_
