# A running Ray cluster through hydra-ray-launcher (pip install -e ".[sweep,ray]"):
#   ray start --head --num-cpus=N                          # on the head; `ray start --address=HEAD:6379` on the others
#   python recipes/train.py -m +sweep=fig4 hydra/launcher=ray_cluster hydra.sweep.dir=<shared folder>/fig4
# RAY_ADDRESS (else auto: the cluster this machine belongs to) picks the cluster. The sweep
# directory must be absolute, on storage every node shares: each job resolves a relative one in
# its Ray worker's own directory (train.py refuses it).
defaults:
  - ray
  - _self_
ray:
  init:
    address: ${oc.env:RAY_ADDRESS,auto}
    object_store_memory: null  # the plugin's own default is refused when connecting to a cluster
    runtime_env:
      env_vars:
        MUJOCO_GL: disable     # nothing is rendered; workers do not inherit the driver's environment
  remote:
    num_cpus: 1                # one run per core (each recipe runs on threads=1)
