"""Datasets in and out of dcur bags: Minari datasets and D4RL-style HDF5 files.

`export_bag(BAG, "minari" | "hdf5", OUT)` writes a teacher's bag as a dataset that
other offline-RL code reads; `import_dataset(DATASET, OUT)` writes a dataset (one of
ours, or anyone's in these formats) as a dcur bag in its stored order, so `dcur learn`
runs any curriculum on it. The formats, their keys and metadata, and how the bag's
unfinished final episode is kept, are in `dcur_ros.datasets.minari` and
`dcur_ros.datasets.hdf5`. `minari` and `h5py` are imported only when used.
"""

from __future__ import annotations

from pathlib import Path

from dcur_ros.datasets.common import DatasetSummary
from dcur_ros.datasets.hdf5 import export_hdf5, import_hdf5
from dcur_ros.datasets.minari import export_minari, import_minari
from dcur_ros.errors import DcurError

EXPORT_FORMATS = ("minari", "hdf5")
IMPORT_FORMATS = ("auto", "minari", "hdf5")
HDF5_SUFFIXES = (".hdf5", ".h5", ".he5")


def export_bag(source: Path | str, fmt: str, out: Path | str, dataset_id: str | None = None,
               overwrite: bool = False) -> DatasetSummary:
    """Write the bag `source` (or a teach run directory) as a `fmt` dataset at `out`."""
    if fmt == "minari":
        return export_minari(source, out, dataset_id=dataset_id, overwrite=overwrite)
    if dataset_id:
        raise DcurError("--dataset-id is for --format minari")
    if fmt == "hdf5":
        return export_hdf5(source, out, overwrite=overwrite)
    raise DcurError(f"unknown dataset format {fmt!r}; choose one of {', '.join(EXPORT_FORMATS)}")


def detect_format(dataset: Path | str) -> str:
    """"hdf5" for a file, "minari" for a directory or a dataset id."""
    path = Path(dataset)
    if path.is_file():
        return "hdf5"
    if path.is_dir():
        return "minari"
    if path.suffix.lower() in HDF5_SUFFIXES:
        raise DcurError(f"HDF5 file {path} does not exist")
    return "minari"


def import_dataset(dataset: Path | str, out: Path | str, fmt: str = "auto", env: str | None = None,
                   data_path: Path | str | None = None, overwrite: bool = False) -> DatasetSummary:
    """Write a Minari dataset (directory, or id in a local data path) or an HDF5 file as the bag `out`."""
    if fmt not in IMPORT_FORMATS:
        raise DcurError(f"unknown dataset format {fmt!r}; choose one of {', '.join(IMPORT_FORMATS)}")
    if fmt == "auto":
        fmt = detect_format(dataset)
    if fmt == "minari":
        return import_minari(dataset, out, env=env, data_path=data_path, overwrite=overwrite)
    if data_path:
        raise DcurError("--minari-path is for Minari datasets")

    return import_hdf5(dataset, out, env=env, overwrite=overwrite)


__all__ = ["EXPORT_FORMATS", "IMPORT_FORMATS", "DatasetSummary", "detect_format", "export_bag",
           "import_dataset"]
