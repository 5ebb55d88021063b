# The shipped offline labeller (navlab/campus/labeller.py ColourHeightLabeller): fixed HSV colour
# and image-height rules for sky, vegetation, grass, road, pavement and building; a placeholder
# for a real segmenter. Used by navlab-data data=campus_labels.
_target_: navlab.campus.labeller.ColourHeightLabeller
horizon: 0.5              # fraction of the image height above which "above" rules apply
sky_hue: [90, 135]        # OpenCV hue range (0-179) of sky
green_hue: [35, 85]       # of vegetation and grass
min_saturation: 60
grey_saturation: 40
sky_value: 200
road_value: 110
