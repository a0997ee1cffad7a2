"""Point-cloud files in and out: PCD, PLY, NPY and KITTI ``.bin``.

PCD (ascii and binary) and PLY (ascii and binary) are parsed here rather than by Open3D, which reads
a PCD whose header promises more points than it holds as garbage (uninitialised memory, values like
6.9e-310) or as an empty cloud with only a warning. Every header is checked against the data that is
actually there; a file that disagrees with itself is a :class:`DataError` naming it and saying what
is wrong. Only ``DATA binary_compressed`` PCD goes through Open3D, with the point count checked.

Writes are atomic (:mod:`kitti_io.atomic`): a full disk or a kill leaves the old file or none, never a
cut-off one; a failed write is a DataError ``cannot write: <reason>`` naming the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_save_npy, atomic_write_bytes
from .errors import DataError
from .velodyne import read_bin

SUFFIXES = (".pcd", ".ply", ".npy", ".bin")

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", **{(t, s): f"{t.lower()}{s}" for t in "IU" for s in (1, 2, 4, 8)}}
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_points(path: str | Path) -> np.ndarray:
    """Read a point cloud as (N, 3) float64 (the xyz columns only; NaN kept as stored).

    Raises:
        DataError: unsupported suffix, missing file, or content that is not an (N, >=3) cloud: a header
            that disagrees with itself or with the data present (cut-off file), an unknown type, a
            .npy that is not a real-valued (N, >=3) array, a .bin whose size is not N x 16 bytes.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise DataError(path, f"unsupported point file type '{suffix}' (use {', '.join(SUFFIXES)})")
    if not path.is_file():
        raise DataError(path, "point file not found")
    if suffix == ".bin":
        return read_bin(path)[:, :3].astype(np.float64)
    if suffix == ".npy":
        return _read_npy(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror or e}") from None
    return (_read_pcd if suffix == ".pcd" else _read_ply)(path, data)


def _read_npy(path: Path) -> np.ndarray:
    from numpy.lib import format as fmt

    try:
        with open(path, "rb") as f:
            version = fmt.read_magic(f)
            read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read_header(f)
            body = path.stat().st_size - f.tell()
    except (ValueError, EOFError, OSError) as e:
        raise DataError(path, f"not a .npy array ({e})") from None
    if dtype.kind not in "fiu" or dtype.hasobject:
        raise DataError(path, f"expected real numbers, got dtype {dtype}")
    if len(shape) != 2 or shape[1] < 3:
        raise DataError(path, f"expected an (N, 3) array, got shape {shape}")
    need = int(np.prod(shape)) * dtype.itemsize
    if body != need:
        raise DataError(path, f"header says shape {shape} of {dtype} ({need} bytes) but {body} bytes follow it"
                              + (" (cut off?)" if body < need else ""))
    arr = np.load(path, allow_pickle=False)
    return arr[:, :3].astype(np.float64)


def _header_lines(path: Path, data: bytes, last: str, what: str):
    """Yield (keyword, values, offset after the line) of a text header up to the line starting ``last``."""
    pos = 0
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise DataError(path, f"{what} header has no '{last}' line (not a {what} file, or cut off)")
        line = data[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if line and not line.startswith("#"):
            key, *vals = line.split()
            yield key.lower(), vals, pos
            if key.lower() == last.lower():
                return


def _need_xyz(path: Path, names: list[str]) -> None:
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise DataError(path, f"no {', '.join(missing)} field (fields: {' '.join(names)})")


def _xyz(arr, names: list[str]) -> np.ndarray:
    """(N, 3) float64 from the columns ``f<i>`` of ``arr`` whose names are x, y, z."""
    return np.stack([arr[f"f{names.index(c)}"] for c in "xyz"], axis=1).astype(np.float64)


def _ascii_table(path: Path, body: bytes, rows: int, cols: int, noun: str, exact: bool) -> np.ndarray:
    """The first ``rows`` non-empty lines of ``body`` as (rows, cols) float64; each must hold ``cols`` values
    (``exact``: and no more lines follow). ``noun``: 'point' or 'vertex', for the messages."""
    lines = [ln.split() for ln in body.decode("ascii", "replace").splitlines() if ln.strip()]
    if len(lines) < rows or (exact and len(lines) > rows):
        plural = {"point": "points", "vertex": "vertices"}[noun]
        raise DataError(path, f"header says {rows} {plural} but {len(lines)} data lines follow it"
                              + (" (cut off?)" if len(lines) < rows else ""))
    lines = lines[:rows]
    for i, vals in enumerate(lines):
        if len(vals) != cols:
            raise DataError(path, f"{noun} {i} has {len(vals)} values, the header says {cols}")
    try:
        return np.array(lines, dtype=np.float64).reshape(rows, cols)
    except ValueError:
        raise DataError(path, f"a {noun} value is not a number") from None


def _read_pcd(path: Path, data: bytes) -> np.ndarray:
    head, body_at = {}, 0
    for key, vals, body_at in _header_lines(path, data, "DATA", "PCD"):
        head[key] = vals
    names = head.get("fields", [])
    sizes, types = head.get("size", []), head.get("type", [])
    counts = head.get("count", ["1"] * len(names))
    if not names or not (len(names) == len(sizes) == len(types) == len(counts)):
        raise DataError(path, f"FIELDS ({len(names)}), SIZE ({len(sizes)}), TYPE ({len(types)}) and COUNT "
                              f"({len(counts)}) disagree")
    try:
        width, height = int(head["width"][0]), int(head.get("height", ["1"])[0])
        points = int(head["points"][0]) if "points" in head else width * height
        sizes, counts = [int(s) for s in sizes], [int(c) for c in counts]
    except (KeyError, IndexError, ValueError):
        raise DataError(path, "WIDTH, HEIGHT, POINTS, SIZE and COUNT must be integers (WIDTH is required)") from None
    if points != width * height or points < 0:
        raise DataError(path, f"POINTS {points} is not WIDTH x HEIGHT = {width} x {height}")
    kinds = []
    for n, t, s, c in zip(names, types, sizes, counts):
        if (t.upper(), s) not in _PCD_TYPES or c < 1:
            raise DataError(path, f"field {n}: TYPE {t} SIZE {s} COUNT {c} is not a valid PCD type")
        if n in ("x", "y", "z") and c != 1:
            raise DataError(path, f"field {n} has COUNT {c}, expected 1")
        kinds.append(_PCD_TYPES[t.upper(), s])
    _need_xyz(path, names)
    mode = head["data"][0].lower() if head["data"] else ""
    body = data[body_at:]
    if mode == "ascii":
        table = _ascii_table(path, body, points, sum(counts), "point", exact=True)
        cols = np.cumsum([0] + counts)
        return table[:, [cols[names.index(c)] for c in "xyz"]]
    if mode == "binary":
        dtype = np.dtype([(f"f{i}", "<" + k, (c,) if c > 1 else ()) for i, (k, c) in enumerate(zip(kinds, counts))])
        need = points * dtype.itemsize
        if len(body) != need:
            raise DataError(path, f"header says {points} points of {dtype.itemsize} bytes ({need} bytes) but "
                                  f"{len(body)} bytes follow it" + (" (cut off?)" if len(body) < need else ""))
        return _xyz(np.frombuffer(body, dtype, count=points), names)
    if mode == "binary_compressed":
        import open3d as o3d

        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pts = np.asarray(o3d.io.read_point_cloud(str(path), format="pcd").points, dtype=np.float64)
        if len(pts) != points:
            raise DataError(path, f"header says {points} points but the compressed data gives {len(pts)} "
                                  "(cut off or corrupt?)")
        return pts.reshape(-1, 3)
    raise DataError(path, f"DATA '{mode}' is not ascii, binary or binary_compressed")


def _read_ply(path: Path, data: bytes) -> np.ndarray:
    if not data.startswith(b"ply"):
        raise DataError(path, "not a PLY file (no 'ply' magic line)")
    fmt, elements, body_at = None, [], 0  # elements: [name, count, [(type, name)], has_list]
    for key, vals, body_at in _header_lines(path, data, "end_header", "PLY"):
        if key == "format":
            fmt = vals[0] if vals else None
        elif key == "element" and len(vals) == 2:
            try:
                elements.append([vals[0], int(vals[1]), [], False])
            except ValueError:
                raise DataError(path, f"element {vals[0]}: count '{vals[1]}' is not an integer") from None
        elif key == "property" and elements:
            if vals[:1] == ["list"]:
                elements[-1][3] = True
            elif len(vals) != 2 or vals[0] not in _PLY_TYPES:
                raise DataError(path, f"property '{' '.join(vals)}' has an unknown type")
            else:
                elements[-1][2].append((_PLY_TYPES[vals[0]], vals[1]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise DataError(path, f"format '{fmt}' is not ascii, binary_little_endian or binary_big_endian")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise DataError(path, "no vertex element")
    k = names.index("vertex")
    if any(e[3] for e in elements[: k + 1]):
        raise DataError(path, "list properties in or before the vertex element are not supported")
    _, count, props, _ = elements[k]
    prop_names = [p[1] for p in props]
    _need_xyz(path, prop_names)
    body = data[body_at:]
    if fmt == "ascii":
        skip = sum(e[1] for e in elements[:k])
        lines = [ln for ln in body.decode("ascii", "replace").splitlines() if ln.strip()]
        table = _ascii_table(path, "\n".join(lines[skip:]).encode(), count, len(props), "vertex",
                             exact=k == len(elements) - 1)
        arr = {f"f{i}": table[:, i] for i in range(len(props))}
        return _xyz(arr, prop_names)
    end = "<" if fmt == "binary_little_endian" else ">"
    dtypes = [np.dtype([(f"f{i}", end + t) for i, (t, _) in enumerate(e[2])]) for e in elements[: k + 1]]
    start = sum(e[1] * d.itemsize for e, d in zip(elements[:k], dtypes[:k]))
    need = start + count * dtypes[k].itemsize
    last = k == len(elements) - 1
    if len(body) < need or (last and len(body) != need):
        raise DataError(path, f"header says {count} vertices ({need} bytes of data up to their end) but "
                              f"{len(body)} bytes follow it" + (" (cut off?)" if len(body) < need else ""))
    return _xyz(np.frombuffer(body, dtypes[k], count=count, offset=start), prop_names)


def pcd_bytes(points: np.ndarray) -> bytes:
    """(N, 3) points as a binary PCD (float32 x y z), byte for byte what Open3D writes."""
    pts = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
    n = len(pts)
    head = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
            f"COUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n")
    return head.encode() + pts.tobytes()


def ply_bytes(points: np.ndarray) -> bytes:
    """(N, 3) points as a binary little-endian PLY of float64 vertices."""
    pts = np.ascontiguousarray(np.asarray(points, dtype="<f8").reshape(-1, 3))
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\nproperty double x\n"
            "property double y\nproperty double z\nend_header\n")
    return head.encode() + pts.tobytes()


def write_points(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 3) points atomically as binary PCD (float32), binary PLY (float64) or NPY (float32).

    Raises:
        DataError: an unsupported suffix, or the write failed (``cannot write: No space left on device``).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if suffix not in (".pcd", ".ply", ".npy"):
        raise DataError(path, f"unsupported output type '{suffix}' (use .pcd, .ply or .npy)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if suffix == ".npy":
            atomic_save_npy(path, pts.astype(np.float32))
        else:
            atomic_write_bytes(path, pcd_bytes(pts) if suffix == ".pcd" else ply_bytes(pts))
    except OSError as e:
        raise DataError(path, f"cannot write: {e.strerror or e}") from None
