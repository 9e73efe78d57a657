"""The results CSV (``apples.csv``): one row per apple per frame.

The thesis columns come first, exactly as the thesis debug CSV (ID, Timestamp,
X_m, Y_m, Z_m, Radius_cm, Theta_rad), then both methods' raw estimates, the 3D
axis, quality figures and, when known, the ground truth (``gt_*``; empty when
unknown). ``applefit run`` writes it, ``applefit bench accuracy --csv`` writes
the same schema with ``gt_*`` filled, and ``applefit report`` reads it.

Writing::

    with ResultsCsvWriter(out_dir / "apples.csv") as writer:
        for frame_index, (stamp_s, apples, ids) in enumerate(frames):
            writer.write_frame(estimate_row(a, apple_id=i, timestamp_s=stamp_s, frame=frame_index)
                               for a, i in zip(apples, ids))

Each ``write_frame`` flushes, so an interrupted run keeps every finished frame.
Reading: ``read_apples_csv(path)`` -> :class:`ApplesTable` (typed numpy columns).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from applefit.errors import InputError
from applefit.result import AppleEstimate

#: The thesis debug CSV columns (Radius in cm as the thesis).
THESIS_COLUMNS: tuple[str, ...] = ("ID", "Timestamp", "X_m", "Y_m", "Z_m", "Radius_cm", "Theta_rad")

#: Every column of ``apples.csv``, in order (pinned in the team contract).
COLUMNS: tuple[str, ...] = THESIS_COLUMNS + (
    "frame", "radius_m", "radius_sigma_m", "method",
    "circle_radius_m", "circle_pc_radius_m", "sphere_radius_m", "sphere_x_m", "sphere_y_m", "sphere_z_m",
    "axis_x", "axis_y", "axis_z", "axis_status", "status", "score", "n_points", "inlier_ratio",
    "cap_angle_deg", "distance_m",
    "gt_id", "gt_radius_m", "gt_visible_fraction", "gt_x_m", "gt_y_m", "gt_z_m",
    "gt_axis_x", "gt_axis_y", "gt_axis_z",
)

#: Columns a file must have to be read (a thesis-style CSV with only these works too).
REQUIRED_COLUMNS: tuple[str, ...] = ("ID", "Timestamp", "X_m", "Y_m", "Z_m", "Radius_cm")

#: Integer columns (never empty in a valid file; ``n_points`` empty reads as 0).
INT_COLUMNS: frozenset[str] = frozenset({"ID", "frame", "n_points"})
#: Text columns.
STR_COLUMNS: frozenset[str] = frozenset({"method", "axis_status", "status"})
#: Everything else is float; empty cells read as NaN. ``gt_id`` is float so that
#: "unknown" can be NaN (IDs are exact in float64 up to 2**53).
FLOAT_COLUMNS: frozenset[str] = frozenset(COLUMNS) - INT_COLUMNS - STR_COLUMNS

GT_COLUMNS: tuple[str, ...] = tuple(c for c in COLUMNS if c.startswith("gt_"))


def _fmt(value: Any, column: str) -> str:
    """One cell: NaN/None -> empty, floats with enough digits for micrometres."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if not math.isfinite(x):
            return ""
        # Stamps are ~1.7e9 s: keep nanoseconds; other values: 10 significant digits.
        return f"{x:.9f}" if column == "Timestamp" else f"{x:.10g}"
    return str(value)


def _truth_get(gt: Any, name: str) -> Any:
    if isinstance(gt, Mapping):
        return gt.get(name)
    return getattr(gt, name, None)


def estimate_row(
    apple: AppleEstimate,
    *,
    apple_id: int,
    timestamp_s: float,
    frame: int,
    score: float = float("nan"),
    gt: Any = None,
) -> dict[str, Any]:
    """One CSV row (column -> value) from an :class:`AppleEstimate`.

    ``gt`` is optional ground truth: an ``applefit.synth.AppleTruth`` or any object
    or mapping with ``apple_id``, ``radius`` (m), ``visible_fraction``, ``center``
    (3,) m and ``axis`` (3,). ``distance_m`` is the range from the camera origin to
    the recommended center.
    """
    center = np.asarray(apple.center, dtype=float).reshape(3)
    sphere = np.asarray(apple.sphere_center, dtype=float).reshape(3)
    axis = np.full(3, np.nan) if apple.axis is None else np.asarray(apple.axis, dtype=float).reshape(3)
    row: dict[str, Any] = {
        "ID": int(apple_id),
        "Timestamp": float(timestamp_s),
        "X_m": center[0], "Y_m": center[1], "Z_m": center[2],
        "Radius_cm": float(apple.radius) * 100.0,
        "Theta_rad": float(apple.theta),
        "frame": int(frame),
        "radius_m": float(apple.radius),
        "radius_sigma_m": float(apple.radius_sigma),
        "method": apple.method,
        "circle_radius_m": float(apple.circle_radius),
        "circle_pc_radius_m": float(apple.circle_pc_radius),
        "sphere_radius_m": float(apple.sphere_radius),
        "sphere_x_m": sphere[0], "sphere_y_m": sphere[1], "sphere_z_m": sphere[2],
        "axis_x": axis[0], "axis_y": axis[1], "axis_z": axis[2],
        "axis_status": apple.axis_status,
        "status": apple.status,
        "score": float(score),
        "n_points": int(apple.n_points),
        "inlier_ratio": float(apple.inlier_ratio),
        "cap_angle_deg": float(apple.cap_angle_deg),
        "distance_m": float(np.linalg.norm(center)),
    }
    if gt is not None:
        gid = _truth_get(gt, "apple_id")
        gc = _truth_get(gt, "center")
        ga = _truth_get(gt, "axis")
        gc = np.full(3, np.nan) if gc is None else np.asarray(gc, dtype=float).reshape(3)
        ga = np.full(3, np.nan) if ga is None else np.asarray(ga, dtype=float).reshape(3)
        radius = _truth_get(gt, "radius")
        vis = _truth_get(gt, "visible_fraction")
        row.update({
            "gt_id": None if gid is None else int(gid),
            "gt_radius_m": None if radius is None else float(radius),
            "gt_visible_fraction": None if vis is None else float(vis),
            "gt_x_m": gc[0], "gt_y_m": gc[1], "gt_z_m": gc[2],
            "gt_axis_x": ga[0], "gt_axis_y": ga[1], "gt_axis_z": ga[2],
        })
    return row


class ResultsCsvWriter:
    """Streaming writer of ``apples.csv``: header first, then rows, flushed after each frame.

    Use as a context manager. Rows are mappings column -> value; missing columns
    are written empty, unknown columns are an :class:`InputError` (a typo must not
    silently drop data).
    """

    def __init__(self, path: str | Path, *, fsync: bool = False) -> None:
        self.path = Path(path)
        self._fsync = fsync
        self._file: io.TextIOWrapper | None = None
        self._writer: Any = None
        self.rows_written = 0
        self.frames_written = 0

    def open(self) -> ResultsCsvWriter:
        if self._file is not None:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise InputError(f"cannot write results CSV {self.path}: {exc.strerror}") from None
        self._writer = csv.writer(self._file, lineterminator="\n")
        self._writer.writerow(COLUMNS)
        self._flush()
        return self

    def __enter__(self) -> ResultsCsvWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if self._file is not None:
            self._flush()
            self._file.close()
            self._file = None

    def _flush(self) -> None:
        assert self._file is not None
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def _cells(self, row: Mapping[str, Any]) -> list[str]:
        unknown = set(row) - set(COLUMNS)
        if unknown:
            raise InputError(f"unknown results CSV column(s) {sorted(unknown)}; known: {list(COLUMNS)}")
        return [_fmt(row.get(c), c) for c in COLUMNS]

    def write_row(self, row: Mapping[str, Any]) -> None:
        """Write one row (not flushed: call :meth:`write_frame` or :meth:`flush` at frame ends)."""
        if self._file is None:
            raise InputError("ResultsCsvWriter is not open (use it as a context manager)")
        self._writer.writerow(self._cells(row))
        self.rows_written += 1

    def write_frame(self, rows: Iterable[Mapping[str, Any]]) -> int:
        """Write all rows of one frame, then flush; returns the number of rows written."""
        cells = [self._cells(r) for r in rows]  # validate all before writing any
        if self._file is None:
            raise InputError("ResultsCsvWriter is not open (use it as a context manager)")
        self._writer.writerows(cells)
        self.rows_written += len(cells)
        self.frames_written += 1
        self._flush()
        return len(cells)

    def flush(self) -> None:
        if self._file is not None:
            self._flush()


@dataclass
class ApplesTable:
    """A results CSV in memory: one numpy array per column (all of equal length).

    Int columns are int64, text columns object arrays of str, the rest float64
    with NaN for empty cells. Columns missing from the file are filled with
    NaN/""/0 and listed in ``missing_columns``.
    """

    path: Path | None
    columns: dict[str, np.ndarray]
    missing_columns: tuple[str, ...] = ()
    extra_columns: tuple[str, ...] = ()
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.columns["ID"])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"no column {name!r} in results table; columns: {list(self.columns)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    @property
    def has_ground_truth(self) -> bool:
        """True when at least one row has a ground-truth radius."""
        return bool(np.isfinite(self.columns["gt_radius_m"]).any())

    def records(self) -> list[dict[str, Any]]:
        """Rows as dicts of Python scalars (int, float, str)."""
        names = list(self.columns)
        cols = [self.columns[n].tolist() for n in names]
        return [dict(zip(names, vals)) for vals in zip(*cols)]

    def select(self, keep: np.ndarray) -> ApplesTable:
        """A new table with the rows where boolean ``keep`` is true (or the given indices)."""
        return ApplesTable(self.path, {k: v[keep] for k, v in self.columns.items()},
                           self.missing_columns, self.extra_columns, list(self.warnings))

    @classmethod
    def from_rows(cls, rows: Iterable[Mapping[str, Any]], *, path: Path | None = None) -> ApplesTable:
        """Build a table from row mappings (as :func:`estimate_row` makes), typed as the reader types them."""
        rows = list(rows)
        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in rows:
            unknown = set(r) - set(COLUMNS)
            if unknown:
                raise InputError(f"unknown results CSV column(s) {sorted(unknown)}")
            w.writerow([_fmt(r.get(c), c) for c in COLUMNS])
        return _parse(text.getvalue(), source=str(path or "<rows>"), path=path)


def _empty_column(name: str, n: int) -> np.ndarray:
    if name in INT_COLUMNS:
        return np.zeros(n, dtype=np.int64)
    if name in STR_COLUMNS:
        return np.array([""] * n, dtype=object)
    return np.full(n, np.nan)


def _parse(text: str, *, source: str, path: Path | None) -> ApplesTable:
    if not text.strip():
        raise InputError(f"results CSV {source} is empty (no header line): was the run interrupted before any frame?")
    warnings: list[str] = []
    lines = text.splitlines(keepends=True)
    # An interrupted writer can leave a last line without its newline: drop it if it is incomplete.
    reader = list(csv.reader(lines))
    header = [h.strip() for h in reader[0]]
    if header and header[0].startswith("\ufeff"):
        header[0] = header[0][1:]
    missing_req = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing_req:
        raise InputError(
            f"results CSV {source} lacks required column(s) {missing_req}; header is {header[:12]}"
            f"{' ...' if len(header) > 12 else ''} (expected the applefit apples.csv columns {list(COLUMNS[:7])} ...)")
    dupes = sorted({h for h in header if header.count(h) > 1})
    if dupes:
        raise InputError(f"results CSV {source} has duplicate column(s) {dupes}")
    body = reader[1:]
    if body and not lines[-1].endswith(("\n", "\r")) and len(body[-1]) != len(header):
        warnings.append(f"dropped an incomplete last line (line {len(reader)}): the run was probably interrupted")
        body = body[:-1]
    body_lines = [(i + 2, r) for i, r in enumerate(body) if any(cell.strip() for cell in r)]
    for lineno, r in body_lines:
        if len(r) != len(header):
            raise InputError(f"results CSV {source} line {lineno}: {len(r)} fields, header has {len(header)}")
    n = len(body_lines)
    columns: dict[str, np.ndarray] = {}
    index = {h: j for j, h in enumerate(header)}
    for name in COLUMNS:
        if name not in index:
            columns[name] = _empty_column(name, n)
            continue
        j = index[name]
        cells = [r[j].strip() for _, r in body_lines]
        if name in STR_COLUMNS:
            columns[name] = np.array(cells, dtype=object)
            continue
        out = np.empty(n, dtype=np.int64 if name in INT_COLUMNS else float)
        for k, cell in enumerate(cells):
            try:
                if name in INT_COLUMNS:
                    if cell == "":
                        if name != "n_points":
                            raise ValueError("empty")
                        out[k] = 0
                    else:
                        value = float(cell)
                        if not value.is_integer():
                            raise ValueError("not an integer")
                        out[k] = int(value)
                else:
                    out[k] = float(cell) if cell else np.nan
            except ValueError:
                lineno = body_lines[k][0]
                raise InputError(
                    f"results CSV {source} line {lineno}, column {name}: "
                    f"{cell!r} is not a valid {'integer' if name in INT_COLUMNS else 'number'}") from None
        columns[name] = out
    extra = tuple(h for h in header if h not in COLUMNS)
    for name in extra:
        j = index[name]
        columns[name] = np.array([r[j] for _, r in body_lines], dtype=object)
    # A thesis-style CSV has only Radius_cm: derive radius_m so readers can rely on it.
    if "radius_m" not in index:
        columns["radius_m"] = columns["Radius_cm"] / 100.0
    if "distance_m" not in index:
        columns["distance_m"] = np.sqrt(columns["X_m"] ** 2 + columns["Y_m"] ** 2 + columns["Z_m"] ** 2)
    if "frame" not in index:
        # Without a frame column, frames are the distinct timestamps in time order.
        _, inverse = np.unique(columns["Timestamp"], return_inverse=True)
        columns["frame"] = inverse.astype(np.int64)
    missing = tuple(c for c in COLUMNS if c not in index)
    return ApplesTable(path, columns, missing, extra, warnings)


def read_apples_csv(path: str | Path) -> ApplesTable:
    """Read a results CSV written by :class:`ResultsCsvWriter` (or a thesis-style CSV).

    Raises :class:`InputError` for a missing, empty (no header) or malformed file,
    naming the line and column. A header with no rows is valid: a run with zero
    apples gives an empty table.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "apples.csv"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"results CSV not found: {path}") from None
    except OSError as exc:
        raise InputError(f"cannot read results CSV {path}: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"results CSV {path} is not UTF-8 text (is it a binary file?)") from None
    if "\x00" in text:
        raise InputError(f"results CSV {path} contains NUL bytes (is it a binary file?)")
    try:
        return _parse(text, source=str(path), path=path)
    except csv.Error as exc:
        raise InputError(f"results CSV {path} is malformed: {exc}") from None


__all__ = [
    "COLUMNS",
    "GT_COLUMNS",
    "REQUIRED_COLUMNS",
    "THESIS_COLUMNS",
    "ApplesTable",
    "ResultsCsvWriter",
    "estimate_row",
    "read_apples_csv",
]
