defaults:
  - /schema/env/gym@_here_
  - _self_
id: MountainCar-v0
