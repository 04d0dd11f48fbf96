# The Slurm runner: every task is a Slurm job, submitted through submitit.
# Ready tasks of one kind with the same request go out together as one job array.
# The store (artifacts, task workdirs, the submitit folder below) must be on a filesystem the
# compute nodes see at the same path. See docs/runners.md ("Slurm").
type: slurm

# Where jobs go. Leave out to use the cluster's default partition / your default account.
partition: ci
# account: my-lab
# qos: normal

# Resources: a task kind declares what it needs (train: 1 gpu, datagen: cpus, ...); these replace
# it for every kind, and `kinds:` replaces it per kind (also partition and qos per kind).
# cpus: 4
# gpus: 1                 # → --gres=gpu:1 (with gpu_type: a100 → --gres=gpu:a100:1)
# gpu_type: a100
# memory_gb: 16
# time_min: 240
kinds:
  datagen: {cpus: 2, memory_gb: 4, time_min: 120}
  eval: {cpus: 2, memory_gb: 4, time_min: 120}
#  train: {gpus: 1, cpus: 8, memory_gb: 32, time_min: 720, partition: gpu}

# Any other sbatch option, one per line (the runner sets array, output, time, mem, gres, ...).
extra_sbatch: []
#  - --constraint=a100
#  - --exclude=node17
# Shell lines run in the job before the task (load modules, activate the environment).
setup: []
#  - module load cuda/12.4
#  - source /shared/envs/cotrainctl/bin/activate
# python: /shared/envs/cotrainctl/bin/python   # default: the coordinator's interpreter

array_parallelism: 64   # at most this many elements of one array run at once (--array=…%64)
max_array_size: 1000    # longer batches are split (keep it under the cluster's MaxArraySize)
folder: slurm           # submitit's scripts, pickles and job logs; relative = under the store
job_name: cotrain       # jobs are named <job_name>-<kind>

# Time limits and preemption: Slurm warns the job signal_delay_s before its limit; the job is
# requeued and the task resumes from the checkpoints in its workdir, at most max_requeues times.
signal_delay_s: 120
max_requeues: 3

poll_interval_s: 10     # how often squeue/sacct are asked (the coordinator polls more often)
# experiment trackers of the trainings when neither --tracker nor COTRAINCTL_TRACKERS says;
# exported into every job, whose Python needs their packages (docs/tracking.md)
# trackers: [tensorboard]
lease_s: 120            # a killed coordinator's tasks are re-attached after this long
