"""Export of runs and corrections: a run directory as a LeRobotDataset v3.0 (docs/export.md).

from unisteer.data import export_lerobot, read_dataset

* :func:`export_lerobot`: a UniSteer / DSRL run directory's rollouts and demo buffer;
* :func:`write_dataset` / :func:`read_dataset` / :func:`check_dataset`: the v3.0 layout itself,
  written with pyarrow and the ffmpeg of imageio-ffmpeg (both imported only when used).
"""

from unisteer.data.export import ExportReport, export_lerobot
from unisteer.data.lerobot_v3 import Dataset, Feature, Frames, check_dataset, read_dataset, write_dataset

__all__ = [
    "Dataset",
    "ExportReport",
    "Feature",
    "Frames",
    "check_dataset",
    "export_lerobot",
    "read_dataset",
    "write_dataset",
]
