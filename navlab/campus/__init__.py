"""The campus pipeline (thesis chapter 4): ROS bags to synchronised, posed, labelled sessions.

Submodules keep their names (``navlab.campus.ingest.ingest`` is the bag reader), so nothing
here shadows a module.
"""

from navlab.campus.ingest import IngestError
from navlab.campus.synthetic import LABELS, SyntheticTruth, write_synthetic_session

__all__ = ["LABELS", "IngestError", "SyntheticTruth", "write_synthetic_session"]
