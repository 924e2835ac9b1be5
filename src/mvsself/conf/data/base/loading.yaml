# What every dataset config shares (each takes it with `defaults: [base/loading@_here_]` and overrides
# what differs): source views per split, the image size and set, where pseudo labels are read, loaders.
n_src_views: {train: 2, val: 2, test: 4}
image_size: null
image_set: train
pseudo_dir: null
batch_size: 1
num_workers: 0
# page-locked batches for a faster, asynchronous copy to the GPU (null: where CUDA is available)
pin_memory: null
