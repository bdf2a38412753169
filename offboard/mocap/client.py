"""Connect to a motion-capture system through libmotioncapture (PyPI ``motioncapture``).

The library's client has two members the pose source uses: ``waitForNextFrame()`` (blocks
until the next frame, GIL released) and ``rigidBodies`` (name -> body with ``position``,
3 floats, and ``rotation`` with ``w, x, y, z``). ``motioncapture.connect(type, cfg)`` holds
the GIL and, for Vicon and OptiTrack, does not return while the server is unreachable (it
retries forever: measured with motioncapture 1.1), so a real backend is first reached from
a child process within ``connect_timeout_s`` (``probe``) and only then connected here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field

# The library's backends (``motioncapture.connect`` type names); the 1.1 wheel on PyPI has
# mock, vicon, optitrack, qualisys and vrpn; newer builds add the rest.
BACKENDS = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "vrpn", "nokov",
            "motionanalysis", "fzmotion", "mock")
EXTRA_HINT = "pip install 'fqlsni[mocap]' (or: pip install motioncapture)"
MOCK_RATE_HZ = 100


class MocapError(ValueError):
    """The motion-capture system cannot be used (library missing, unreachable, no such body)."""


class MocapUnavailable(MocapError):
    """The optional dependency is not installed."""


def import_library():
    try:
        import motioncapture  # noqa: PLC0415 (optional extra)
    except ImportError as exc:
        raise MocapUnavailable(
            f"motion-capture pose sources need the optional extra: {EXTRA_HINT} ({exc})") from exc
    return motioncapture


@dataclass(frozen=True)
class MocapSpec:
    """``--pose BACKEND[:HOST][:BODY]``. ``options``: the library's own keys (``port``,
    ``interface_ip``, ``port_command``, ``rigid_bodies`` for the mock, ...)."""

    backend: str
    host: str = ""
    body: str = ""
    options: dict = field(default_factory=dict)

    def library_config(self) -> dict[str, str]:
        cfg = {k: str(v) for k, v in self.options.items()}
        if self.host:
            cfg.setdefault("hostname", self.host)
        if self.backend == "mock":
            body = self.body or "body"
            cfg.setdefault("rigid_bodies", f"{body}(0,0,0,1,0,0,0)")  # at the origin, level
            cfg.setdefault("frequency", str(MOCK_RATE_HZ))
        return cfg

    @property
    def label(self) -> str:
        return ":".join(p for p in (self.backend, self.host, self.body) if p)


def parse_spec(spec: str, options: dict | None = None) -> MocapSpec:
    """'vicon:HOST[:BODY]' / 'mock[:BODY]' -> MocapSpec; ValueError if not a backend."""
    backend, _, rest = spec.partition(":")
    if backend not in BACKENDS:
        raise ValueError(f"'{backend}' is not a motion-capture backend ({', '.join(BACKENDS)})")
    if backend == "mock":
        return MocapSpec("mock", "", rest, dict(options or {}))
    host, _, body = rest.rpartition(":") if ":" in rest else (rest, "", "")  # HOST may be HOST:PORT
    if not host:
        raise ValueError(f"--pose {spec}: name the server, {backend}:HOST[:BODY]")
    return MocapSpec(backend, host, body, dict(options or {}))


_PROBE = """
import json, sys
import motioncapture
mc = motioncapture.connect(sys.argv[1], json.loads(sys.argv[2]))
mc.waitForNextFrame()
print(json.dumps(sorted(mc.rigidBodies)), flush=True)
"""


def probe(spec: MocapSpec, timeout_s: float) -> list[str]:
    """Reach the server from a child process (connect, one frame) within ``timeout_s``; the
    names of the rigid bodies it streams. MocapError says why not."""
    import_library()
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE, spec.backend, json.dumps(spec.library_config())],
                           capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired as exc:
        raise MocapError(f"{spec.label}: no frame from the {spec.backend} server at {spec.host} within "
                         f"{timeout_s:g} s (is it running and streaming, and the address right?)") from exc
    if p.returncode != 0:
        why = (p.stderr.strip().splitlines() or ["exit code %d" % p.returncode])[-1]
        raise MocapError(f"{spec.label}: cannot connect: {why}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def connect(spec: MocapSpec, timeout_s: float = 5.0):
    """The library's client, connected (real backends probed first, see the module doc)."""
    lib = import_library()
    if spec.backend != "mock":
        names = probe(spec, timeout_s)
        if spec.body and spec.body not in names:
            raise MocapError(f"{spec.label}: no rigid body '{spec.body}' in the stream "
                             f"(it has: {', '.join(names) or 'none'})")
    try:
        return lib.connect(spec.backend, spec.library_config())
    except RuntimeError as exc:
        raise MocapError(f"{spec.label}: {exc}") from exc
