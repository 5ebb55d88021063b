# ROS bags (ROS1 .bag, ROS2 sqlite3 or mcap; no ROS install needed) -> a campus session
# (navlab/campus/ingest.py): images/cam<id>-<stamp>.jpg, scans/<stamp>.npy, poses.npz,
# camera_info.json, extrinsics.json, then the cameras' clock offsets (sync.json, Shi-Tomasi + LK
# motion starts aligned to camera 1). The manifest says complete only once everything is written.
#   navlab-data data=campus_ingest 'data.bags=[run1.bag]' data.extrinsics=calib.json
# Defaults read the synthetic bags of data=campus_synthetic.
bags: ["${paths.data_dir}/campus/synthetic_bags/session.bag"]
out: ${paths.data_dir}/campus/session
topics:
  cameras: {1: /cam1/color/image_raw, 2: /cam2/color/image_raw, 3: /cam3/color/image_raw,
            4: /cam4/color/image_raw, 5: /cam5/color/image_raw}
  camera_info: {1: /cam1/color/camera_info, 2: /cam2/color/camera_info, 3: /cam3/color/camera_info,
                4: /cam4/color/camera_info, 5: /cam5/color/camera_info}
  lidar: /velodyne_points
  odometry: /odom
# Camera id -> 4x4 T_lidar_cam (camera coords -> LiDAR coords): a JSON file of that mapping (e.g.
# the extrinsics.json data=campus_synthetic writes) or the mapping itself.
extrinsics: ${paths.data_dir}/campus/synthetic_bags/extrinsics.json
jpeg_quality: 95
workers: 2               # threads encoding images while the bags are read (output unchanged)
overwrite: false
# motion_start: a camera starts when this percentile of its corners' displacements from the first
# frame exceeds threshold_px. The median (50) ignores passers-by but lags 0.2-0.5 s in a camera
# looking along the motion (synthetic rig); the maximum at 0.2 px was within one frame of the truth
# on seeds 0-4, and fits the thesis's static session start.
sync:
  percentile: 100.0
  threshold_px: 0.2
