defaults:
  - /schema/protocol/gym@_here_
  - _self_
