# A synthetic campus session as ROS bags, with its ground truth (navlab/campus/synthetic.py): five
# cameras (15 Hz, known clock offsets) and a 16-beam LiDAR (10 Hz) on a robot that stands still, then
# drives a route through a procedural town; odometry at 50 Hz. Writes session.bag (ROS1),
# session_ros2/ (sqlite3), truth.npz and extrinsics.json under out.
#   navlab-data data=campus_synthetic
out: ${paths.data_dir}/campus/synthetic_bags
seed: 0
cameras: 5
seconds: 6.0
still_s: 2.0
width: 160
height: 120
image_format: raw        # raw (sensor_msgs/Image) | compressed (CompressedImage, JPEG)
formats: [ros1, ros2]    # ros1 | ros2 | mcap
