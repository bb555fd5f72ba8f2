# No run.mcap (summary.json, config.yaml and run.log are still written).
defaults:
  - /schema/logger/logger@_here_
  - _self_
enabled: false
