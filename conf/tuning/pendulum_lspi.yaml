# @package _global_
# env=pendulum approx=lspi, as the thesis ran it (4.2.3): LSPI is given the thesis's sample
# count for the preset (big 1,902,621 / medium 183,618 / small 648), fitted once and judged
# once. So many experiences are logged thinned. Override on the command line as usual
# (protocol.thesis_experiences=false agent.experiences=N, or agent.experiences=N alone; logger.every=1).
protocol:
  mode: once
  thesis_experiences: true
logger:
  every: 1000
