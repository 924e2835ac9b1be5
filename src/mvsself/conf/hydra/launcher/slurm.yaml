# @package hydra.launcher
# SLURM sweeps: every job of a multirun becomes one SLURM job, submitted by Hydra's submitit launcher
# (an optional dependency: `pip install -e '.[cluster]'`; nothing else in conf/ needs it).
#
#   python run.py -m hydra/launcher=slurm hydra.launcher.partition=gpu \
#       task=self_train trainer=ddp ckpt=/path/unsup_final.pt pseudo.consistency.r_max=1,2,4
#
# One task per GPU: submitit starts the job in every task, Lightning reads its rank and the node list
# from SLURM_* (no spawning), and the tasks of a job share its folder. Several nodes:
# `trainer.num_nodes=2` (nodes below follows it). trainer=ddp's devices=auto then finds the
# gpus_per_node GPUs of each node; set trainer.devices to the same number if you give one. One GPU per
# job instead (a sweep of single-GPU runs): `trainer=gpu hydra.launcher.gpus_per_node=1`.
# Submission needs a login node with sbatch; `hydra/launcher=submitit_local` runs the same jobs on
# this machine. Every field: hydra_plugins/hydra_submitit_launcher/config.py (SlurmQueueConf).
defaults:
  - submitit_slurm
  - _self_

# minutes before SLURM stops the job (a DTU self-training run of 2 x 10 epochs fits in a day on 4 GPUs)
timeout_min: 1440
nodes: ${oc.select:trainer.num_nodes,1}
gpus_per_node: 4
tasks_per_node: ${.gpus_per_node}
cpus_per_task: 8
# per node
mem_gb: 128
partition: null
account: null
qos: null
constraint: null
# More sbatch options, e.g. {mail-type: END, mail-user: me@example.org}
additional_parameters: {}
# Resubmissions of a job that reached timeout_min: the resubmitted job runs in the same folder, where
# task=self_train resumes from checkpoints/self-last.ckpt.
max_num_timeout: 0
# how many jobs of the sweep run at once
array_parallelism: 16
