# Semantic labels of every scan's points (thesis 4.3.4): each camera's image nearest the scan is
# labelled by the labeller, the points are projected into it (eq. 4.1: K [R|t]), each point takes
# its majority label, and DBSCAN keeps each label's largest cluster; labels/<stamp>.json per scan
# with the categories of thesis table 4.3 (conf/campus/categories.yaml).
# The labeller is the top-level group `labeller` (conf/labeller/: colour_height, mask_files, or
# any class with `vocabulary` and label(image, *, camera_id, stamp_ns) by _target_):
#   navlab-data data=campus_labels data.session=... labeller=mask_files labeller.root=...
session: ${paths.data_dir}/campus/session
categories: null          # null: conf/campus/categories.yaml
max_dt_s: 0.05            # a camera votes with its image nearest the scan, if this close
occlusion_tolerance_m: null
occlusion_block_px: 4
dbscan:
  eps_m: 0.5
  min_samples: 5
