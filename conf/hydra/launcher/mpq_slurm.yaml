# A SLURM sweep: mpq run -m hydra/launcher=mpq_slurm env=seller approx=moving,table seed=0,1,2
# Needs the [cluster] extra (hydra-submitit-launcher). Adjust partition and limits to your site.
defaults:
  - submitit_slurm

partition: null
timeout_min: 60
cpus_per_task: 1
mem_gb: 4
tasks_per_node: 1
nodes: 1
array_parallelism: 64
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
