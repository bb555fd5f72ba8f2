defaults:
  - /schema/approx/batch@_here_
  - _self_
