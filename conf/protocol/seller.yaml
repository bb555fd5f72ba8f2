defaults:
  - /schema/protocol/seller@_here_
  - _self_
