# @package _global_
# The paper's claim against the control that decides it, on the built-in data: from each seed's
# unsupervised initialisation (150 steps), 120 more unsupervised steps, one pseudo-label round of 120
# steps, and 120 steps on the ground truth; each model scored on the held-out scan and on six test
# scans (5-10). A job took 59-72 minutes at one thread on a shared 2-core AMD EPYC (docs/results.md,
# "The fair control"). One job per seed, then one table:
#   python run.py -m experiment=control_cpu seed=1,2,3
#   python run.py task=summary summary.dir=outputs/experiment/control_cpu/<time> \
#     'summary.metrics=[gap_closed/pcd/overall,gap_closed/depth/abs_err,unsup/pcd/overall,labels/pcd/overall,truth/pcd/overall]'
# The label strategies (conf/pseudo/labels) against one seed's finished job <run>: only their label arms,
# the unsupervised and ground-truth arms' scores taken from <run> (same initialisation, seed and steps):
#   python run.py -m experiment=control_cpu seed=2 'pseudo/labels=mesh,consistency,soft' 'control.arms=[labels]' \
#     ckpt=<run>/checkpoints/unsup_final.pt control.compare_with=<run>
# With the lean taken out of every arm's test depths (eval.shift=true, a default since 2026-12-24; the labels'
# shift is one too) the mesh labels beat more unsupervised steps on the cloud in 3 of 5 seeds and on the held-out
# depth in 5 of 5 (docs/results.md, "Taking the lean out" and "Two more seeds of the fair control"); with both
# shifts, from this preset's 150-step initialisation, in 1 of 5 and 4 of 5 ("The fair control with both shifts as
# defaults"); with the labels within a pixel of the fused depths and the unsupervised loss on the rest, in 3 of 5
# and 3 of 5, and better than the paper's labels on the cloud in 5 of 5 ("Labels where the fusion has depths");
# with the labels the photographs contradict dropped as well (the defaults since), in 4 of 5 and 5 of 5 ("Labels
# the photographs contradict"). Every arm is also scored on the unseen scene (eval.unseen). The paper's protocol:
# pseudo/shift=none eval.shift=false pseudo.labels.support_px=null pseudo/check=none pseudo.synthesis.weight=0.
defaults:
  - override /data: synthetic
  - override /trainer: cpu
  - override /pseudo: default

task: control

data:
  # scans are seeded by [generator seed, scan]: scans 1-5 are those of the default data
  root: ${paths.data_dir}/synthetic_control
  generator:
    test_scans: [5, 6, 7, 8, 9, 10]

control:
  steps: 120

hydra:
  run:
    dir: ${paths.root_dir}/outputs/experiment/control_cpu/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.root_dir}/outputs/experiment/control_cpu/${now:%Y-%m-%d_%H-%M-%S}
