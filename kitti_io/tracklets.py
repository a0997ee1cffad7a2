"""KITTI raw ``tracklet_labels.xml``: reading (hardened XML) and writing (for simulated drives).

The file is a boost-serialization archive: ``tracklets/item*``, each with objectType, h, w, l,
first_frame and ``poses/item*`` carrying tx ty tz (bottom centre, velodyne frame) rx ry rz, state,
occlusion, occlusion_kf, truncation, amt_occlusion, amt_occlusion_kf, amt_border_l, amt_border_r,
amt_border_kf. Parsing goes through defusedxml, which refuses entity declarations (no "billion laughs"
expansion, no external entities).
"""
from __future__ import annotations

from dataclasses import astuple, dataclass, field, fields
from pathlib import Path
from xml.etree.ElementTree import ParseError

import defusedxml.ElementTree as SafeET
from defusedxml import DefusedXmlException

from .atomic import atomic_write_text
from .boxes import Box
from .errors import DataError

# KITTI's devkit: state 1 = interpolated, 2 = labelled; occlusion 0 visible, 1 partly, 2 fully;
# truncation 0 in image, 1 truncated, 2 outside image, 99 ignore.


@dataclass(frozen=True)
class TrackletPose:
    """One frame of a tracklet. Positions in the velodyne frame, metres; angles in radians."""

    tx: float
    ty: float
    tz: float
    rx: float
    ry: float
    rz: float
    state: int
    occlusion: int
    occlusion_kf: int
    truncation: int
    amt_occlusion: float
    amt_occlusion_kf: int
    amt_border_l: float
    amt_border_r: float
    amt_border_kf: int


POSE_FIELDS = tuple(f.name for f in fields(TrackletPose))
_INT_FIELDS = {f.name for f in fields(TrackletPose) if f.type in ("int", int)}


@dataclass(frozen=True)
class Tracklet:
    """One tracked object: its class, fixed size, first frame and one pose per frame from there."""

    object_type: str
    h: float
    w: float
    l: float
    first_frame: int
    poses: tuple[TrackletPose, ...] = field(default_factory=tuple)

    @property
    def frames(self) -> range:
        return range(self.first_frame, self.first_frame + len(self.poses))

    def box(self, frame: int) -> Box:
        """The box at ``frame`` (velodyne frame); KeyError when the track is not present then."""
        i = frame - self.first_frame
        if not 0 <= i < len(self.poses):
            raise KeyError(frame)
        p = self.poses[i]
        return Box(p.tx, p.ty, p.tz, self.l, self.w, self.h, p.rz)


def _text(elem, tag: str, path: Path) -> str:
    child = elem.find(tag)
    if child is None or child.text is None:
        raise DataError(path, f"tracklet entry without <{tag}>")
    return child.text.strip()


def read_tracklets(path: str | Path) -> list[Tracklet]:
    """Parse ``tracklet_labels.xml``; the list index is the track id.

    Raises:
        DataError: missing file, malformed or unsafe XML, or a tracklet lacking a field.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "tracklet file not found")
    try:
        root = SafeET.parse(str(path)).getroot()
    except (ParseError, DefusedXmlException) as e:
        raise DataError(path, f"not a valid tracklet XML file ({e.__class__.__name__}: {e})") from None
    tracklets_elem = root.find("tracklets")
    if tracklets_elem is None:
        raise DataError(path, "no <tracklets> element")
    out = []
    try:
        for item in tracklets_elem.findall("item"):
            poses = []
            poses_elem = item.find("poses")
            for p in [] if poses_elem is None else poses_elem.findall("item"):
                vals = {}
                for name in POSE_FIELDS:
                    s = _text(p, name, path)
                    vals[name] = int(float(s)) if name in _INT_FIELDS else float(s)
                poses.append(TrackletPose(**vals))
            out.append(
                Tracklet(
                    object_type=_text(item, "objectType", path),
                    h=float(_text(item, "h", path)),
                    w=float(_text(item, "w", path)),
                    l=float(_text(item, "l", path)),
                    first_frame=int(_text(item, "first_frame", path)),
                    poses=tuple(poses),
                )
            )
    except ValueError as e:
        raise DataError(path, f"bad number in tracklet file ({e})") from None
    declared = tracklets_elem.find("count")
    if declared is not None and declared.text and int(declared.text) != len(out):
        raise DataError(path, f"declares {declared.text} tracklets but holds {len(out)}")
    return out


def _fmt(v) -> str:
    return str(v) if isinstance(v, int) else repr(float(v))


def write_tracklets(path: str | Path, tracklets: list[Tracklet]) -> None:
    """Write tracklets in the boost-serialization layout KITTI's devkit and pykitti users expect (atomically;
    OSError on failure)."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>',
        "<!DOCTYPE boost_serialization>",
        '<boost_serialization signature="serialization::archive" version="9">',
        '<tracklets class_id="0" tracking_level="0" version="0">',
        f"\t<count>{len(tracklets)}</count>",
        "\t<item_version>1</item_version>",
    ]
    for k, t in enumerate(tracklets):
        lines.append('\t<item class_id="1" tracking_level="0" version="1">' if k == 0 else "\t<item>")
        lines += [
            f"\t\t<objectType>{t.object_type}</objectType>",
            f"\t\t<h>{_fmt(t.h)}</h>",
            f"\t\t<w>{_fmt(t.w)}</w>",
            f"\t\t<l>{_fmt(t.l)}</l>",
            f"\t\t<first_frame>{t.first_frame}</first_frame>",
            '\t\t<poses class_id="2" tracking_level="0" version="0">',
            f"\t\t\t<count>{len(t.poses)}</count>",
            "\t\t\t<item_version>2</item_version>",
        ]
        for j, p in enumerate(t.poses):
            first = k == 0 and j == 0
            lines.append('\t\t\t<item class_id="3" tracking_level="0" version="2">' if first else "\t\t\t<item>")
            for name, v in zip(POSE_FIELDS, astuple(p)):
                lines.append(f"\t\t\t\t<{name}>{_fmt(v)}</{name}>")
            lines.append("\t\t\t</item>")
        lines += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    lines += ["</tracklets>", "</boost_serialization>", ""]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines))
