# A "street-view-like" shifted evaluation set (thesis Fig. 2.5, lower table): a class-balanced,
# shuffled draw of a recorded split (data=fpv_bev's held-out towns) re-rendered from a car-roof
# camera under other lighting and palettes, blurred and JPEG-compressed; labels and BEVs stay the
# source's (navlab/envs/pointnav/shifted.py). Written to root/<split>; evaluate with
#   navlab-eval run=outputs/pretrain/<run> split=shifted
root: ${paths.data_dir}/fpv_bev
source: heldout        # the split re-rendered
split: shifted         # the new split's name
per_class: 200         # rows per road class (the thesis's validation set is balanced)
camera_height_m: 2.5   # Street View's roof camera (navlab-data data=fpv_bev records at 1 m)
fov_deg: 90.0          # the thesis's crops: 90 degrees
blur_sigma: 0.8        # pixels; 0: none
jpeg_quality: 50       # 100: no compression
shard_size: 10000
