defaults:
  - /schema/approx/table@_here_
  - _self_
