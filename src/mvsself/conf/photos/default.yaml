# Your own photographs -> one scene of the MVSNet test layout, <out>/<scene>/{cams,images,pair.txt}:
#   python run.py task=sfm photos.images=FOLDER [photos.scene=NAME] [photos.max_side=1600]
#   python run.py task=import_colmap photos.model=PROJECT/sparse/0 photos.images=PROJECT/images
# then train on it with data.root=<out> (the command is logged at the end). Keys and types: the schema
# conf/schema.py::PhotosSchema; the stages: src/mvsself/photos/sfm.py (structure from motion, pycolmap:
# pip install 'mvsself[photos]') and src/mvsself/photos/importer.py (undistortion, depth ranges, pairs).
defaults:
  - /schema/photos@_here_
  - _self_

# The folder of photographs (.jpg .jpeg .png .tif .tiff .bmp, any case; other files are skipped and logged).
images: null
# task=import_colmap: the COLMAP sparse model (cameras, images, points3D; .bin or .txt) of those photographs.
model: null
# The layout's root (data.root of the training) and the scene's folder name in it (null: the photographs'
# folder's name, its parent's when it is called images).
out: ${paths.data_dir}/photos
scene: null
# Where structure from motion works (database, sparse/0, sfm_summary.json; null: <out>/<scene>/sfm); a rerun
# skips its finished stages.
work_dir: null
# Write over a scene folder that holds another dataset, import or structure from motion (otherwise refused).
overwrite: false

# Structure from motion (mvsself.photos.sfm.SfmParams).
# auto: exhaustive matching (every pair) up to exhaustive_max_images photographs, else sequential (each with the
# next sequential_overlap ones by name: video frames); or force exhaustive | sequential.
matcher: auto
exhaustive_max_images: 100
sequential_overlap: 10
# SIMPLE_RADIAL (measured best with PINHOLE and SIMPLE_PINHOLE on DTU scan 24, and the only one of them robust
# on a 10-view synthetic scene; OPENCV overfits), or SIMPLE_PINHOLE | PINHOLE | RADIAL | OPENCV | FULL_OPENCV.
camera_model: SIMPLE_RADIAL
# One camera per image size, shared by its photographs (false: one camera a photograph).
single_camera: true
# Refine the principal point in the bundle adjustments, when every camera has principal_point_min_images
# photographs (DTU scan 24: 0.18 deg instead of 0.45 deg of relative-rotation error).
refine_principal_point: true
principal_point_min_images: 10
# SIFT features per photograph, and the longer side (pixels) it downscales photographs to first.
max_features: 8192
max_image_size: 3200
num_threads: -1
seed: ${seed}

# The layout (mvsself.photos.ImportParams): every view resized to image_size [width, height], or its longer
# side to at most max_side (never enlarged; null and null: the photographs' size); photographs of several sizes
# need image_size. depth_num planes in the cam files; n_sources source views per reference in pair.txt.
image_size: null
max_side: null
depth_num: 192
n_sources: 10

progress: true
# COLMAP's own log (verbose) beside the stages' lines.
verbose: false
