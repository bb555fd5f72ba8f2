# A Ray sweep: mpq run -m hydra/launcher=mpq_ray env=seller approx=moving,table seed=0,1,2
# Needs the [cluster] extra (hydra-ray-launcher). address: null starts a local Ray; set it to
# your cluster's head ("auto" when launched on a node of the cluster).
defaults:
  - ray

ray:
  init:
    address: null
    # Ray's own default. Without the key, the launcher sets 75 MB, which Ray refuses when
    # it joins a running cluster ("When connecting to an existing cluster,
    # object_store_memory must not be provided"): address=auto would never start a job
    object_store_memory: null
  remote:
    num_cpus: 1
