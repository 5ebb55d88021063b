# COLMAP cameras of a session's images -> the similarity into the LiDAR world and its RMS error
# (navlab/campus/align.py): COLMAP images are paired by file name with the LiDAR poses
# interpolated at their synchronised stamps; Kabsch/Umeyama on the camera centres. Writes
# <session>/alignment.json.
#   navlab-data data=campus_align data.colmap=sparse/0/images.bin
session: ${paths.data_dir}/campus/session
colmap: ${data.session}/colmap/images.txt   # COLMAP's images.txt, or images.bin (binary model)
scale: true      # monocular structure from motion is up to scale
max_dt_s: 0.05   # an image needs a LiDAR pose within this many seconds of its stamp
