# Masks a segmenter (Grounded-SAM, a GPT-4 + SAM pipeline, hand labels) wrote beforehand
# (navlab/campus/labeller.py MaskFileLabeller): <root>/cam<id>-<stamp_ns>.png per image, the
# image's size, single-channel 8/16-bit, value v > 0 = vocabulary[v - 1], 0 = unlabelled.
#   navlab-data data=campus_labels labeller=mask_files labeller.root=/data/masks
_target_: navlab.campus.labeller.MaskFileLabeller
root: ${data.session}/masks
vocabulary: null          # null: <root>/vocabulary.json, a JSON list of label names
