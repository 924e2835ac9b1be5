# Several GPUs, on one node or many: Lightning's DDP, one process per GPU, each on its share of every
# batch (the batch size is per GPU). Pseudo-label rounds are made by all processes together, each
# inferring its share of the views and surfacing its share of the scenes (mvsself.pseudo, mvsself.dist);
# round and run folders must be on a filesystem every node sees. Evaluation is shared too (held-out
# views and whole test scans); task=eval trains nothing, so launch it with torchrun to share it.
#
# Launching (Lightning reads the launcher's environment and never spawns where one did):
#   one node, Lightning spawns:  python run.py task=self_train trainer=ddp            (every visible GPU)
#   torchrun, per node:          torchrun --nnodes=2 --nproc_per_node=4 --rdzv_backend=c10d \
#                                  --rdzv_endpoint=HOST:29500 run.py task=self_train trainer=ddp \
#                                  trainer.devices=4 trainer.num_nodes=2 hydra.run.dir=outputs/ddp_run
#   SLURM (sbatch --nodes=2 --ntasks-per-node=4 --gpus-per-node=4), one srun task per GPU:
#                                srun python run.py task=self_train trainer=ddp trainer.devices=4 \
#                                  trainer.num_nodes=2 hydra.run.dir=outputs/ddp_$SLURM_JOB_ID
#   SLURM sweeps from a login node: python run.py -m hydra/launcher=slurm trainer=ddp ... (hydra/launcher/slurm.yaml)
# Not -m with Hydra's own launcher: Lightning starts the other ranks by re-running the command line, sweep and
# all; the run stops at start-up saying so (mvsself.tasks.devices).
# devices x num_nodes must equal the launcher's process count (nproc_per_node / ntasks-per-node).
# Give every process the same hydra.run.dir: the default one holds the launch time, which each
# process reads for itself.
# CPU (tests, debugging): trainer=ddp trainer.accelerator=cpu trainer.devices=2 trainer.sync_batchnorm=false
# (gloo; torch's SyncBatchNorm trains on GPUs only).
defaults:
  - gpu  # the GPU trainer (its 40-epoch schedule and logging), on several devices
  - _self_

devices: auto
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  # null: nccl on GPUs, gloo on CPU
  process_group_backend: null
  # Collectives wait this long for the slowest rank: a pseudo-label round waits at the end of each
  # stage for the rank with the largest scenes (Screened Poisson at octree depth 11 takes minutes).
  timeout:
    _target_: datetime.timedelta
    minutes: 120
  # every parameter of CVP-MVSNet gets a gradient every step
  find_unused_parameters: false
# The 3D U-Net has batch norms and DDP trains with a few samples per GPU: normalise over all of them.
sync_batchnorm: true
use_distributed_sampler: true
