# @package _global_
# The batch learner with batches of 10201 and 10 extra iterations (thesis 4.1.5, Table 4.2).
approx:
  batch_size: 10201
  extra_iterations: 10
