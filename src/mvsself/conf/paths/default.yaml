# Every path of a run comes from here: under MVSSELF_ROOT (run.py sets it to the checkout), else the
# current folder (the installed `mvsself` command).
root_dir: ${oc.env:MVSSELF_ROOT,.}
# Datasets (the synthetic data is generated here on first use).
data_dir: ${paths.root_dir}/data
# The shared folder beside the checkout (real DTU scan 24 lives in shared/data/dtu_real).
shared_dir: ${paths.root_dir}/../shared
output_dir: ${hydra:runtime.output_dir}
