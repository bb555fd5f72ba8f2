# @package _global_
# The batch learner with batches of 441 and 46 extra iterations (thesis 4.1.5, Table 4.2).
approx:
  batch_size: 441
  extra_iterations: 46
