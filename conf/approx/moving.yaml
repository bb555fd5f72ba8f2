defaults:
  - /schema/approx/moving@_here_
  - _self_
