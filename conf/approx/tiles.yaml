defaults:
  - /schema/approx/tiles@_here_
  - _self_
