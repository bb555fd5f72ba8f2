# @package _global_
# The batch learner with batches of 2601 and 10 extra iterations (thesis 4.1.5, Table 4.2).
approx:
  batch_size: 2601
  extra_iterations: 10
