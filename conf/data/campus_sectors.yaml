# An ingested campus session -> sectors of images_per_sector images (all cameras) with their
# scans, a merged cloud, occupancy and elevation maps per sector (sectors/<i>/), and the
# sequence graph (sequence_graph.json: sectors and the transforms between neighbours) that BeoGym
# reads (navlab/campus/session.py build_sectors).
#   navlab-data data=campus_sectors data.session=...
session: ${paths.data_dir}/campus/session
images_per_sector: 1250   # the thesis: 1250 images of five cameras, about 167 scans
maps:                     # navlab/campus/maps.py occupancy_and_elevation
  resolution_m: 0.2
  ground_band_m: [-0.3, 0.3]
  obstacle_band_m: [0.3, 2.0]
  min_points: 2
  ground_percentile: 10.0
  ground_window_m: 2.0
