# What every trainer config shares (each takes it with `defaults: [base/lightning@_here_]`).
_target_: lightning.Trainer
devices: 1
default_root_dir: ${paths.output_dir}
# -1: no limit (the CPU preset counts steps, the GPU presets epochs); `trainer.max_steps=N` works with each.
max_steps: -1
# 32-true (default), bf16-mixed or 16-mixed: Lightning's autocast, the geometry stays float32 (the tasks
# refuse other values at start-up; mvsself.tasks.devices). model.conv_autocast=bfloat16 is the model's own.
precision: 32-true
# Bit-reproducible runs are a CPU matter: the default CPU runs are, without this. true on a GPU trains with
# deterministic='warn' and says it is not bit-reproducible (grid_sample, bicubic upsampling and reflection
# padding have no deterministic CUDA backward; mvsself.tasks.devices).
deterministic: false
# cuDNN benchmarking (torch.backends.cudnn.benchmark); null: Lightning's default (off). The GPU presets: true.
benchmark: null
