defaults:
  - /schema/approx/lspi@_here_
  - _self_
