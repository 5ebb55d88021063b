"""A CSV logger that keeps the rows of the run it resumes."""

from __future__ import annotations

import csv
import os

from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.loggers.logger import rank_zero_experiment


class _KeepingWriter(ExperimentWriter):
    """Lightning's writer deletes an existing ``metrics.csv``; this one carries its rows over.

    Rows at or after the first step the resumed run logs are dropped when it first saves: the
    resumed run logs those steps again from its checkpoint.
    """

    def __init__(self, log_dir: str) -> None:
        self._rows: list[dict[str, str]] = []
        header: list[str] = []
        path = os.path.join(log_dir, self.NAME_METRICS_FILE)
        if os.path.isfile(path):
            with open(path, newline="") as f:
                reader = csv.DictReader(f)
                self._rows, header = list(reader), list(reader.fieldnames or [])
        super().__init__(log_dir)
        self.metrics_keys = sorted(header)

    def _check_log_dir_exists(self) -> None:
        """Keeps what is there (the parent warns, then deletes ``metrics.csv``)."""

    def save(self) -> None:
        if self._rows and self.metrics:
            first = min(int(m["step"]) for m in self.metrics)
            kept = [r for r in self._rows if r.get("step") and int(r["step"]) < first]
            with open(self.metrics_file_path, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=self.metrics_keys)
                writer.writeheader()
                writer.writerows(kept)
            self._rows = []
        super().save()


class ResumableCSVLogger(CSVLogger):
    """``CSVLogger`` whose ``metrics.csv`` survives ``resume=``: old rows stay, replayed ones go."""

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _KeepingWriter(log_dir=self.log_dir)
        return self._experiment
