"""Per-image label masks: the ``labeller=`` plug-in point and the label -> category mapping.

A labeller turns an RGB image into an (H, W) int32 mask that indexes its ``vocabulary`` (-1 =
unlabelled); :mod:`navlab.campus.projection` carries the masks onto the LiDAR points. The thesis
(4.3.1-4.3.3) asks GPT-4 for each image's candidate labels and segments them with Grounded-SAM;
navlab ships :class:`ColourHeightLabeller`, a placeholder of fixed colour rules, so that the
pipeline runs offline, and :class:`MaskFileLabeller`, which reads masks that a segmenter
(Grounded-SAM, ...) wrote beforehand, one PNG per image. The config group ``labeller``
(conf/labeller/) picks one: ``navlab-data data=campus_labels labeller=mask_files
labeller.root=...``. A user who has a model in Python plugs it in by ``_target_``: any class
with a ``vocabulary`` and a ``label`` method as in :class:`Labeller`, e.g.
``labeller._target_=mypackage.GroundedSamLabeller +labeller.checkpoint=/models/gsam.pth``.

Label names are grouped into the 12 categories of the thesis's table 4.3 by a YAML file
(``conf/campus/categories.yaml``, :func:`load_categories`) of the form
``Category: [label, label, ...]``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
import yaml

from navlab.storage.atomic import atomic_write_bytes

CATEGORIES = (
    "Vehicle",
    "Nature",
    "Human",
    "Ground",
    "Structure",
    "Street Furniture",
    "Architectural Elements",
    "General Objects",
    "Signs and Symbols",
    "Materials",
    "Lighting",
    "Miscellaneous",
)
DEFAULT_CATEGORIES = Path(__file__).resolve().parents[2] / "conf" / "campus" / "categories.yaml"


@runtime_checkable
class Labeller(Protocol):
    """Makes a label mask for one camera image.

    Attributes:
        vocabulary: the label names that mask values index.
    """

    vocabulary: Sequence[str]

    def label(self, image: np.ndarray, *, camera_id: int, stamp_ns: int) -> np.ndarray:
        """Labels an image.

        Args:
            image: (H, W, 3) uint8 RGB.
            camera_id: the camera (1-based), for labellers that treat cameras differently.
            stamp_ns: the image's (synchronised) stamp, for labellers that batch by time.

        Returns:
            (H, W) int32 vocabulary index per pixel, -1 unlabelled.
        """
        ...


class ColourHeightLabeller:
    """A rule-based offline labeller from colour and image height; a placeholder for real ones.

    Rules, on OpenCV HSV (hue 0-179, saturation and value 0-255), first match wins; "above" means
    above the row ``horizon * H`` (the horizon of a level camera at its principal point):

    1. sky: above, blue-ish hue in ``sky_hue`` with saturation >= ``min_saturation``, or above
       and bright (value >= ``sky_value``) with saturation < ``grey_saturation`` (overcast).
    2. green hue in ``green_hue`` with saturation >= ``min_saturation``: vegetation above, grass
       below.
    3. grey (saturation < ``grey_saturation``) below: road when value < ``road_value``, else
       pavement.
    4. everything else: building.

    Every pixel gets a label, so the masks are dense, unlike a segmenter's.
    """

    vocabulary = ("sky", "vegetation", "grass", "road", "pavement", "building")
    SKY, VEGETATION, GRASS, ROAD, PAVEMENT, BUILDING = range(6)

    def __init__(
        self,
        *,
        horizon: float = 0.5,
        sky_hue: tuple[int, int] = (90, 135),
        green_hue: tuple[int, int] = (35, 85),
        min_saturation: int = 60,
        grey_saturation: int = 40,
        sky_value: int = 200,
        road_value: int = 110,
    ) -> None:
        if not 0.0 <= horizon <= 1.0:
            raise ValueError(f"horizon: expected a fraction of the image height, got {horizon}")
        self.horizon = horizon
        self.sky_hue = sky_hue
        self.green_hue = green_hue
        self.min_saturation = min_saturation
        self.grey_saturation = grey_saturation
        self.sky_value = sky_value
        self.road_value = road_value

    def label(self, image: np.ndarray, *, camera_id: int, stamp_ns: int) -> np.ndarray:
        """Labels an image by the class rules; ``camera_id`` and ``stamp_ns`` are unused."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"image: expected (H, W, 3) uint8 RGB, got {image.dtype} {image.shape} "
                f"(camera {camera_id}, stamp {stamp_ns})"
            )
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
        hue, sat, val = (hsv[..., c].astype(np.int32) for c in range(3))
        h = image.shape[0]
        above = (np.arange(h) < self.horizon * h)[:, None]
        coloured = sat >= self.min_saturation
        grey = sat < self.grey_saturation
        blue = coloured & (hue >= self.sky_hue[0]) & (hue <= self.sky_hue[1])
        green = coloured & (hue >= self.green_hue[0]) & (hue <= self.green_hue[1])
        rules = [
            (above & (blue | (grey & (val >= self.sky_value))), self.SKY),
            (green & above, self.VEGETATION),
            (green, self.GRASS),
            (grey & ~above & (val < self.road_value), self.ROAD),
            (grey & ~above, self.PAVEMENT),
        ]
        return np.select([m for m, _ in rules], [v for _, v in rules], self.BUILDING).astype(
            np.int32
        )


class MaskFileLabeller:
    """Label masks written beforehand by any segmenter: ``<root>/cam<id>-<stamp_ns>.png``.

    Each mask is named as its image (``images/cam<id>-<stamp_ns>.jpg``) and has its size; a
    single-channel 8- or 16-bit PNG whose value ``v > 0`` means ``vocabulary[v - 1]`` and 0
    unlabelled. The vocabulary is ``<root>/vocabulary.json`` (a JSON list of label names) unless
    given. :func:`write_mask` writes such files.

    Args:
        root: the masks' directory.
        vocabulary: the label names; default: read from ``<root>/vocabulary.json``.

    Raises:
        ValueError: the vocabulary file is missing or not a list of names.
    """

    def __init__(self, root: str | Path, *, vocabulary: Sequence[str] | None = None) -> None:
        self.root = Path(root)
        if vocabulary is None:
            path = self.root / "vocabulary.json"
            try:
                vocabulary = json.loads(path.read_text())
            except (OSError, ValueError) as e:
                raise ValueError(
                    f"{path}: cannot read the masks' vocabulary (a JSON list of label names; or "
                    f"set labeller.vocabulary): {e}"
                ) from e
            if not isinstance(vocabulary, list) or not all(isinstance(v, str) for v in vocabulary):
                raise ValueError(f"{path}: expected a JSON list of label names")
        self.vocabulary = tuple(vocabulary)

    def label(self, image: np.ndarray, *, camera_id: int, stamp_ns: int) -> np.ndarray:
        """Reads the image's mask.

        Raises:
            ValueError: the mask is missing, unreadable, of another size, or holds a value past
                the vocabulary; the message names the file.
        """
        path = self.root / f"cam{camera_id}-{stamp_ns}.png"
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise ValueError(f"{path}: no readable mask for image cam{camera_id}-{stamp_ns}.jpg")
        if mask.ndim != 2 or mask.shape != np.shape(image)[:2]:
            raise ValueError(
                f"{path}: expected a single-channel mask of the image's size "
                f"{np.shape(image)[:2]}, got shape {mask.shape}"
            )
        if int(mask.max()) > len(self.vocabulary):
            raise ValueError(
                f"{path}: value {int(mask.max())} is past the vocabulary of "
                f"{len(self.vocabulary)} labels (1..{len(self.vocabulary)}, 0 unlabelled)"
            )
        return mask.astype(np.int32) - 1


def write_mask(root: str | Path, camera_id: int, stamp_ns: int, mask: np.ndarray) -> Path:
    """Writes an (H, W) vocabulary-index mask (-1 unlabelled) as :class:`MaskFileLabeller`
    reads it, atomically.

    Raises:
        ValueError: an index below -1 or above 65534.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.min(initial=0) < -1 or mask.max(initial=0) > 65534:
        raise ValueError(f"mask: expected (H, W) indices in -1..65534, got {mask.shape}")
    ok, png = cv2.imencode(".png", (mask.astype(np.int64) + 1).astype(np.uint16))
    if not ok:
        raise ValueError("cv2.imencode failed on the mask")
    path = Path(root) / f"cam{camera_id}-{stamp_ns}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, png.tobytes())
    return path


def load_categories(path: str | Path = DEFAULT_CATEGORIES) -> dict[str, str]:
    """Reads a ``Category: [label, ...]`` YAML file into label -> category.

    Args:
        path: the file; the default is navlab's transcription of thesis table 4.3.

    Returns:
        label name -> one of :data:`CATEGORIES`.

    Raises:
        ValueError: naming the file and the problem: an unknown category, a non-list entry, or a
            label listed twice (with both places).
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"{path}: cannot read categories ({e})") from e
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a mapping of category -> list of labels")
    out: dict[str, str] = {}
    for category, labels in doc.items():
        if category not in CATEGORIES:
            raise ValueError(f"{path}: unknown category {category!r}; expected one of {CATEGORIES}")
        if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
            raise ValueError(f"{path}: {category}: expected a list of label names")
        for label in labels:
            if label in out:
                raise ValueError(
                    f"{path}: label {label!r} is listed twice ({out[label]} and {category})"
                )
            out[label] = category
    return out
