# dask-jobqueue configuration of marv_jax workers (docs/cluster.md). Load it with
#   DASK_CONFIG=docs/cluster python run_on_slurm.py      # dask reads every YAML file there
# or copy it to ~/.config/dask/jobqueue.yaml. One batch job = one node: as many worker
# processes as cores, one thread and one JAX device each (a chunk is one task on one core).
# tests/engine/test_cluster.py renders both job scripts from this file.
jobqueue:
  slurm:
    name: marv-worker
    cores: 16                    # threads per job: processes × 1
    processes: 16                # one worker process per core
    memory: 32GiB                # per job (≈ 0.5 GiB per worker is plenty for chunks of 1024)
    walltime: "02:00:00"
    queue: null                  # your partition, or pass queue=... to SLURMCluster
    account: null                # your project, or pass account=...
    interface: null              # e.g. ib0 when the nodes talk over InfiniBand
    local-directory: $TMPDIR     # Dask's spill and scratch space, node-local
    death-timeout: 120
    job-script-prologue:
      - export XLA_FLAGS=--xla_force_host_platform_device_count=1
      - export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
      - export JAX_COMPILATION_CACHE_DIR=$HOME/.cache/marv_jax/jax   # later workers load the kernel
      - source $HOME/venvs/marv/bin/activate   # the environment with marv_jax[cluster]
    job-extra-directives: []
    worker-extra-args: []
  pbs:
    name: marv-worker
    cores: 16
    processes: 16
    memory: 32GiB
    walltime: "02:00:00"
    queue: null
    account: null
    interface: null
    local-directory: $TMPDIR
    death-timeout: 120
    resource-spec: select=1:ncpus=16:mem=32GB
    job-script-prologue:
      - export XLA_FLAGS=--xla_force_host_platform_device_count=1
      - export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
      - export JAX_COMPILATION_CACHE_DIR=$HOME/.cache/marv_jax/jax
      - source $HOME/venvs/marv/bin/activate
    job-extra-directives: []
    worker-extra-args: []
