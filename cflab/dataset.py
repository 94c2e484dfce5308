"""The data-set folder layout, its crash-safe writer, and a checking loader.

Layout (the twin and a real rig write the same; a hand-made folder works too)::

    data/<name>/meta.json        rig config, camera model, seed, cflab version, plan, created
    data/<name>/forces.csv       index,image,fx_N,fy_N[,fz_N,stage_m,stage_steps,t_s,...]
    data/<name>/images/NNNNNN.png  8-bit lossless frames

``forces.csv`` columns: ``index`` (0, 1, 2, … without gaps), ``image`` (path relative to the
folder), ``fx_N``, ``fy_N`` (force on the catheter tip in the bending-plane frame, N); optional
``fz_N``, ``stage_m`` (stage position), ``stage_steps``, ``t_s`` (rig clock when the sample was
complete, s); the twin adds the ground truth ``fx_true_N``, ``fy_true_N`` and ``contact``
(free/stick/slip).

Crash safety (:class:`DatasetWriter`): each image is written to a temporary file, flushed,
fsync'ed and renamed into place; only then is its CSV row appended, flushed and fsync'ed. A
process killed at any moment leaves either a complete sample or an orphan image without a row
(removed by :meth:`DatasetWriter.open` on resume) and at most a partial last CSV line (cut).
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import io
import json
import logging
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from cflab import __version__
from cflab._io import atomic_write_bytes as _atomic_write
from cflab.exceptions import DatasetError  # noqa: F401

__all__ = ["DatasetError", "Dataset", "DatasetWriter", "load_dataset", "REQUIRED_COLUMNS"]

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("index", "image", "fx_N", "fy_N")
_FORCE_COLUMNS = ("fx_N", "fy_N", "fz_N", "fx_true_N", "fy_true_N", "fz_true_N")


def _fmt(v: Any) -> str:
    """CSV text for a value; floats use ``repr`` so they round-trip exactly."""
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return str(v)


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of a PNG from its header, or of any image OpenCV reads; None if
    unreadable."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
    except OSError:
        return None
    if len(head) >= 24 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return (w, h) if w > 0 and h > 0 else None
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return None if img is None else (img.shape[1], img.shape[0])


def _rows_str(rows: list) -> str:
    rows = [int(r) if isinstance(r, (int, np.integer)) else r for r in rows]
    return f"{rows[:10]}{' …' if len(rows) > 10 else ''} ({len(rows)} row(s))"


@dataclass
class Dataset:
    """A loaded, checked data set.

    Attributes
    ----------
    path : Path
        The folder.
    meta : dict
        Contents of ``meta.json`` (``{}`` if the folder has none).
    table : pandas.DataFrame
        ``forces.csv``, sorted by ``index``.
    image_size : tuple of int
        (width_px, height_px), the same for all images.
    """

    path: Path
    meta: dict
    table: Any
    image_size: tuple[int, int]

    def __len__(self) -> int:
        return len(self.table)

    @property
    def forces_N(self) -> np.ndarray:
        """(n, 2) measured forces [fx_N, fy_N]."""
        return self.table[["fx_N", "fy_N"]].to_numpy(dtype=float)

    @property
    def true_forces_N(self) -> np.ndarray | None:
        """(n, 2) twin ground-truth forces, or None for data sets without ground truth."""
        if {"fx_true_N", "fy_true_N"} <= set(self.table.columns):
            return self.table[["fx_true_N", "fy_true_N"]].to_numpy(dtype=float)
        return None

    def image_path(self, i: int) -> Path:
        """Path of the image of row ``i`` (position, not index value)."""
        return self.path / str(self.table["image"].iloc[i])

    def read_image(self, i: int, grey: bool = True) -> np.ndarray:
        """Read the image of row ``i`` (8-bit grey by default)."""
        import cv2

        p = self.image_path(i)
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DatasetError(f"{p}: cannot read image")
        return img

    def images(self, grey: bool = True) -> Iterator[np.ndarray]:
        """Iterate over all images in row order."""
        for i in range(len(self)):
            yield self.read_image(i, grey)

    def fingerprint(self) -> str:
        """SHA-256 over ``forces.csv`` and every image's bytes: identifies the data's content."""
        h = hashlib.sha256()
        h.update((self.path / "forces.csv").read_bytes())
        for i in range(len(self)):
            h.update(self.image_path(i).read_bytes())
        return h.hexdigest()


def load_dataset(path: str | Path, *, check_images: bool = True) -> Dataset:
    """Read and check a data-set folder.

    Parameters
    ----------
    path : path
        Folder holding ``forces.csv``, images and optionally ``meta.json``.
    check_images : bool
        Check every image exists, is readable and has the same size (PNG headers are read
        without decoding; other formats are decoded).

    Raises
    ------
    DatasetError
        Missing folder or ``forces.csv``, missing columns, non-numeric or NaN forces, duplicate
        or missing indices, missing/unreadable images, mixed image sizes — naming rows and files.

    Examples
    --------
    >>> from cflab import AcquisitionPlan, acquire, load_dataset, open_rig
    >>> with open_rig(seed=1) as rig:
    ...     _ = acquire(rig, "tiny", AcquisitionPlan(n_samples=2), seed=1, progress=False)
    >>> ds = load_dataset("tiny")
    >>> len(ds), ds.forces_N.shape
    (2, (2, 2))
    """
    import pandas as pd

    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: data-set folder does not exist")
    csv_path = path / "forces.csv"
    if not csv_path.is_file():
        raise DatasetError(f"{csv_path}: missing (a data set needs forces.csv)")
    meta: dict = {}
    meta_path = path / "meta.json"
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{meta_path}: not valid JSON ({exc})") from None
    try:
        table = pd.read_csv(csv_path, dtype={"image": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{csv_path}: cannot parse CSV ({exc})") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise DatasetError(f"{csv_path}: missing column(s) {missing}; "
                           f"required {list(REQUIRED_COLUMNS)}, found {list(table.columns)}")
    if len(table) == 0:
        raise DatasetError(f"{csv_path}: no samples")
    idx = pd.to_numeric(table["index"], errors="coerce")
    bad = table.index[idx.isna() | (idx != idx.round())].tolist()
    if bad:
        raise DatasetError(f"{csv_path}: non-integer 'index' in CSV rows {_rows_str(bad)}")
    idx = idx.astype(np.int64)
    dup = sorted(set(idx[idx.duplicated()].tolist()))
    if dup:
        raise DatasetError(f"{csv_path}: duplicate index value(s) {_rows_str(dup)}")
    table = table.assign(index=idx).sort_values("index").reset_index(drop=True)
    expected = np.arange(idx.min(), idx.min() + len(idx))
    if idx.min() != 0 or not np.array_equal(table["index"].to_numpy(), expected):
        have = set(table["index"].tolist())
        gaps = [i for i in range(int(table["index"].max()) + 1) if i not in have]
        raise DatasetError(f"{csv_path}: indices must run 0..{len(table) - 1} without gaps; "
                           f"missing index value(s) {_rows_str(gaps)}")
    for col in [c for c in _FORCE_COLUMNS if c in table.columns]:
        vals = pd.to_numeric(table[col], errors="coerce")
        bad = table["index"][~np.isfinite(vals.to_numpy(dtype=float))].tolist()
        if bad:
            raise DatasetError(f"{csv_path}: NaN, infinite or non-numeric {col} at index "
                               f"{_rows_str(bad)}")
        table[col] = vals.astype(float)
    if table["image"].isna().any():
        bad = table["index"][table["image"].isna()].tolist()
        raise DatasetError(f"{csv_path}: empty 'image' at index {_rows_str(bad)}")
    size: tuple[int, int] | None = None
    if check_images:
        missing_files, unreadable, sizes = [], [], {}
        for i, name in zip(table["index"], table["image"]):
            p = path / name
            if not p.is_file():
                missing_files.append(name)
                continue
            s = _image_size(p)
            if s is None:
                unreadable.append(name)
            else:
                sizes.setdefault(s, []).append(name)
        if missing_files:
            raise DatasetError(f"{path}: image file(s) listed in forces.csv are missing: "
                               f"{_rows_str(missing_files)}")
        if unreadable:
            raise DatasetError(f"{path}: unreadable image file(s): {_rows_str(unreadable)}")
        if len(sizes) > 1:
            common = max(sizes, key=lambda k: len(sizes[k]))
            odd = [n for s, names in sizes.items() if s != common for n in names]
            raise DatasetError(f"{path}: mixed image sizes: most are {common[0]}x{common[1]}, "
                               f"but {_rows_str(odd)} differ "
                               f"({', '.join(f'{w}x{h}' for (w, h) in sizes if (w, h) != common)})")
        size = next(iter(sizes))
    else:
        size = _image_size(path / table["image"].iloc[0]) or (0, 0)
    return Dataset(path, meta, table, size)


class DatasetWriter:
    """Append samples to a data-set folder atomically; resume after a crash.

    Parameters
    ----------
    path : path
        The folder (created if missing).
    meta : dict
        Metadata describing the run (config, seed, plan, ...). Written to ``meta.json`` on
        first use; on reopening, the stored ``meta['identity']`` must equal this one's.
    columns : sequence of str
        CSV columns after ``index,image``.
    overwrite : bool
        Delete an existing data set of a different identity instead of refusing.
    """

    def __init__(self, path: str | Path, meta: dict, columns: list[str], *,
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        self.meta = dict(meta)
        self.columns = ["index", "image", *columns]
        self.overwrite = overwrite
        self._csv = None

    # ---------------------------------------------------------------- opening / recovery
    def open(self, resume: bool) -> int:
        """Prepare the folder; return the number of complete samples already stored.

        With ``resume=False`` an existing non-empty data set is an error (unless
        ``overwrite``). With ``resume=True`` the folder must hold the same identity; partial
        writes of an interrupted run are cleaned up and the count of complete samples returned.
        """
        p = self.path
        images = p / "images"
        meta_path = p / "meta.json"
        csv_path = p / "forces.csv"
        if meta_path.exists() or csv_path.exists():
            old = {}
            try:
                old = (json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.exists()
                       else {})
            except json.JSONDecodeError:
                old = {"identity": "<unreadable meta.json>"}
            same = old.get("identity") == self.meta.get("identity")
            if not same or not resume:
                if not self.overwrite:
                    if not same:
                        diff = _diff(old.get("identity"), self.meta.get("identity"))
                        raise DatasetError(
                            f"{p}: holds a data set with a different configuration ({diff}); "
                            "choose another folder or pass overwrite=True (--overwrite)")
                    raise DatasetError(f"{p}: already holds a data set; pass resume=True "
                                       "(--resume) to continue it or overwrite=True (--overwrite)")
                self._wipe()
        p.mkdir(parents=True, exist_ok=True)
        images.mkdir(exist_ok=True)
        if not meta_path.exists():
            self.meta.setdefault("created", _dt.datetime.now(_dt.timezone.utc).isoformat())
            self.meta.setdefault("cflab_version", __version__)
            _atomic_write(meta_path, (json.dumps(self.meta, indent=2) + "\n").encode())
        else:
            self.meta = json.loads(meta_path.read_text(encoding="utf-8"))
        n = self._recover(csv_path, images)
        self._csv = open(csv_path, "a", encoding="utf-8", newline="")
        return n

    def _wipe(self) -> None:
        for f in ("meta.json", "forces.csv"):
            (self.path / f).unlink(missing_ok=True)
        if (self.path / "images").is_dir():
            for f in (self.path / "images").iterdir():
                f.unlink()
        log.warning("overwriting data set in %s", self.path)

    def _recover(self, csv_path: Path, images: Path) -> int:
        header = ",".join(self.columns) + "\n"
        if not csv_path.exists() or csv_path.stat().st_size == 0:
            _atomic_write(csv_path, header.encode())
            n = 0
        else:
            raw = csv_path.read_bytes()
            if not raw.endswith(b"\n"):  # a row cut by a crash: drop it
                cut = raw.rfind(b"\n") + 1
                log.warning("%s: dropping a partial last line (%d bytes)", csv_path, len(raw) - cut)
                raw = raw[:cut]
                with open(csv_path, "r+b") as fh:
                    fh.truncate(cut)
                    fh.flush()
                    os.fsync(fh.fileno())
            lines = raw.decode("utf-8").splitlines()
            if not lines or lines[0] + "\n" != header:
                raise DatasetError(f"{csv_path}: header {lines[:1]} does not match "
                                   f"{header.strip()!r}")
            rows = list(csv.reader(io.StringIO("\n".join(lines[1:]))))
            for k, row in enumerate(rows):
                if len(row) != len(self.columns) or int(row[0]) != k:
                    raise DatasetError(f"{csv_path}: row {k + 1} is not sample {k} ({row[:2]}); "
                                       "the data set is not a clean prefix and cannot be resumed")
            n = len(rows)
        # images without a row (crash between image and row) and temporary files go
        for f in images.iterdir():
            stem = f.name.split(".")[0]
            if f.name.endswith(".tmp") or (stem.isdigit() and int(stem) >= n):
                f.unlink()
        return n

    def stored_rows(self) -> list[dict]:
        """The stored CSV rows as dicts of strings (for resuming)."""
        with open(self.path / "forces.csv", encoding="utf-8", newline="") as fh:
            return list(csv.DictReader(fh))

    # ---------------------------------------------------------------- writing
    def append(self, index: int, image: np.ndarray, values: dict) -> None:
        """Write one sample: the image atomically, then its CSV row (flushed, fsync'ed)."""
        import cv2

        if self._csv is None:
            raise RuntimeError("DatasetWriter.open() must be called first")
        name = f"images/{index:06d}.png"
        ok, buf = cv2.imencode(".png", image)
        if not ok:
            raise DatasetError(f"{self.path / name}: PNG encoding failed")
        _atomic_write(self.path / name, buf.tobytes())
        missing = [c for c in self.columns[2:] if c not in values]
        if missing:
            raise ValueError(f"sample {index}: missing value(s) for column(s) {missing}")
        line = ",".join([str(index), name] + [_fmt(values[c]) for c in self.columns[2:]]) + "\n"
        self._csv.write(line)
        self._csv.flush()
        os.fsync(self._csv.fileno())

    def update_meta(self, **fields: Any) -> None:
        """Atomically add fields to ``meta.json`` (e.g. the tare offsets at the start)."""
        self.meta.update(fields)
        _atomic_write(self.path / "meta.json", (json.dumps(self.meta, indent=2) + "\n").encode())

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None


def _diff(a: Any, b: Any, prefix: str = "") -> str:
    """Name the first differing fields of two nested dicts."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                out.append(_diff(a.get(k), b.get(k), f"{prefix}{k}."))
        return "; ".join(out[:3]) or "identical"
    return f"{prefix.rstrip('.')}: stored {a!r} vs requested {b!r}"
