"""A motion-capture system's world and body frames mapped to NED / FRD (docs/mocap.md).

A frame is given by which signed source axis each NED (or FRD) axis is: ``"x,-y,-z"`` means
north = +X, east = -Y, down = -Z of the system's world (Z-up: Vicon, Qualisys, VRPN from
either). The same syntax maps the rigid body's own axes to forward, right, down. After the
axis map, ``yaw_deg`` turns the world about down (the lab's chosen "north" against the
system's forward axis) and ``offset_ned_m`` moves its origin. A rigid body defined level and
facing the system's forward axis has the world's axes, so the body map defaults to the
world's.

    p_ned = Rz(yaw) W p_src + offset           (W: world axis map)
    R_frd->ned = Rz(yaw) W R_src B^T           (B: body axis map, R_src: the body's rotation)

Presets (``PRESETS``): ``zup`` (X forward, Y left, Z up: Vicon, Qualisys, VRPN), ``yup``
(OptiTrack Motive's default Y up: X forward, Z right), ``enu`` (ROS: X east, Y north, Z up,
body FLU), ``ned`` (already NED / FRD). Per backend default: ``BACKEND_FRAMES``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

Matrix = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]

PRESETS = {"zup": "x,-y,-z", "yup": "x,z,-y", "enu": "y,x,-z", "ned": "x,y,z"}
# body axes of the presets (forward, right, down in terms of the body's own axes)
PRESET_BODIES = {"zup": "x,-y,-z", "yup": "x,z,-y", "enu": "x,-y,-z", "ned": "x,y,z"}
BACKEND_FRAMES = {"vicon": "zup", "qualisys": "zup", "vrpn": "zup", "optitrack": "yup",
                  "optitrack_closed_source": "yup", "nokov": "zup", "motionanalysis": "zup",
                  "fzmotion": "zup", "mock": "zup"}


class FrameError(ValueError):
    """A frame specification that is not a proper rotation or cannot be parsed."""


def axis_map(spec: str) -> Matrix:
    """'x,-y,-z' -> the rotation matrix whose row i picks the signed source axis of target
    axis i; FrameError unless it is a proper rotation (a permutation with det +1)."""
    parts = [p.strip().lower() for p in spec.split(",")]
    if len(parts) != 3:
        raise FrameError(f"axis map '{spec}': expected three signed axes like 'x,-y,-z'")
    rows = []
    for p in parts:
        sign = -1.0 if p.startswith("-") else 1.0
        name = p.lstrip("+-")
        if name not in ("x", "y", "z"):
            raise FrameError(f"axis map '{spec}': '{p}' is not one of x, y, z with an optional sign")
        row = [0.0, 0.0, 0.0]
        row["xyz".index(name)] = sign
        rows.append(tuple(row))
    m = tuple(rows)
    if sorted(r.index(next(v for v in r if v)) for r in m) != [0, 1, 2]:
        raise FrameError(f"axis map '{spec}': each source axis must be used once")
    if abs(_det(m) - 1.0) > 1e-9:
        raise FrameError(f"axis map '{spec}' mirrors the frame (determinant -1): flip one sign")
    return m


@dataclass(frozen=True)
class MocapFrame:
    """World and body axis maps (``axis_map`` syntax), a yaw of the world about down (deg),
    and the NED position of the system's origin (m)."""

    world: str = PRESETS["zup"]
    body: str = PRESET_BODIES["zup"]
    yaw_deg: float = 0.0
    offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "zup"

    def __post_init__(self) -> None:
        w, b = axis_map(self.world), axis_map(self.body)
        if not (math.isfinite(self.yaw_deg) and len(self.offset_ned_m) == 3
                and all(math.isfinite(v) for v in self.offset_ned_m)):
            raise FrameError("mocap frame: yaw_deg and offset_ned_m must be finite (offset: 3 values)")
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        rz = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
        object.__setattr__(self, "_world", _mul(rz, w))
        object.__setattr__(self, "_body_t", _transpose(b))

    def position_ned(self, p_src) -> tuple[float, float, float]:
        w, o = self._world, self.offset_ned_m
        x, y, z = float(p_src[0]), float(p_src[1]), float(p_src[2])
        return tuple(w[i][0] * x + w[i][1] * y + w[i][2] * z + o[i] for i in range(3))

    def quat_frd_to_ned(self, q_src_wxyz) -> tuple[float, float, float, float]:
        """The body's rotation (body -> world of the system, w, x, y, z) as FRD -> NED (w >= 0)."""
        r = _mul(_mul(self._world, quat_to_matrix(q_src_wxyz)), self._body_t)
        return matrix_to_quat(r)


def parse_frame(spec: str | None, backend: str = "vicon") -> MocapFrame:
    """``--mocap-frame``: None (the backend's default), a preset name, a TOML file
    (``FILE.toml``: keys world, body, yaw_deg, offset_ned_m, optionally under ``[frame]``), or
    ``key=value`` tokens separated by spaces or ';' (``world=x,z,-y body=x,z,-y yaw_deg=90``;
    ``preset=yup`` starts from a preset)."""
    if spec is None or not spec.strip():
        spec = BACKEND_FRAMES.get(backend, "zup")
    spec = spec.strip()
    if spec in PRESETS:
        return MocapFrame(PRESETS[spec], PRESET_BODIES[spec], name=spec)
    if spec.endswith(".toml"):
        try:
            with open(spec, "rb") as f:
                table = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise FrameError(f"mocap frame file {spec}: {exc}") from exc
        return frame_from_table(table.get("frame", table), spec)
    table: dict = {}
    for tok in spec.replace(";", " ").split():
        key, sep, value = tok.partition("=")
        if not sep:
            raise FrameError(f"--mocap-frame '{spec}': '{tok}' is not key=value (or use a preset: "
                             f"{', '.join(PRESETS)})")
        table[key] = value if key in ("world", "body", "preset") else _floats(key, value)
    return frame_from_table(table, spec)


def frame_from_table(table: dict, where: str) -> MocapFrame:
    unknown = set(table) - {"preset", "world", "body", "yaw_deg", "offset_ned_m"}
    if unknown:
        raise FrameError(f"mocap frame {where}: unknown key(s) {sorted(unknown)}")
    preset = table.get("preset", "zup")
    if preset not in PRESETS:
        raise FrameError(f"mocap frame {where}: preset '{preset}' is not one of {', '.join(PRESETS)}")
    world = table.get("world", PRESETS[preset])
    offset = table.get("offset_ned_m", (0.0, 0.0, 0.0))
    yaw = table.get("yaw_deg", 0.0)
    try:
        return MocapFrame(world, table.get("body", world if "world" in table else PRESET_BODIES[preset]),
                          float(yaw[0] if isinstance(yaw, tuple) else yaw),
                          tuple(float(v) for v in offset), name=where)
    except (TypeError, ValueError) as exc:
        raise FrameError(f"mocap frame {where}: {exc}") from exc


def _floats(key: str, value: str):
    try:
        vals = tuple(float(v) for v in value.split(","))
    except ValueError as exc:
        raise FrameError(f"mocap frame: {key}={value} is not a number list") from exc
    return vals if key == "offset_ned_m" else vals[0]


def quat_to_matrix(q) -> Matrix:
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-9:
        raise ValueError("degenerate quaternion")
    w, x, y, z = w / n, x / n, y / n, z / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def matrix_to_quat(r: Matrix) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0 (Shepperd's method)."""
    tr = r[0][0] + r[1][1] + r[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s)
    elif r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        s = 2.0 * math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2])
        q = ((r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s)
    elif r[1][1] > r[2][2]:
        s = 2.0 * math.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2])
        q = ((r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1])
        q = ((r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s)
    n = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[0] < 0 else 1.0
    return tuple(sign * v / n for v in q)


def _mul(a: Matrix, b: Matrix) -> Matrix:
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def _transpose(a: Matrix) -> Matrix:
    return tuple(tuple(a[j][i] for j in range(3)) for i in range(3))


def _det(m: Matrix) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))
