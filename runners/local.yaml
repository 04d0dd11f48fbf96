# The local runner: worker processes on this machine.
# cpus / gpus: slots shared by running tasks ("auto" = every core / every visible GPU).
# A task asks for cpus and gpus (train: 2 cpus, or 1 gpu on CUDA); GPU tasks get their own
# CUDA_VISIBLE_DEVICES. lease_s: how long a coordinator's claim on a running task lasts
# without renewal (a killed coordinator's tasks are reclaimed after it).
type: local
cpus: auto
gpus: auto
memory_gb: auto
lease_s: 60
# watchdogs: stop a task after time_limit_factor × its estimated time_min, or when its
# heartbeat (progress.json) has not moved for stall_min minutes; 0 turns either off
time_limit_factor: 2
stall_min: 30
overrides:
  # small models train faster as parallel one-thread jobs than as one two-thread job
  train: {cpus: 1}
# experiment trackers of the trainings (tensorboard, mlflow, wandb) when neither --tracker nor
# COTRAINCTL_TRACKERS says; files in each training's work folder (docs/tracking.md)
# trackers: [tensorboard]
