"""Markers as plain data, and the change-only stream that publishes them (no ROS import).

`MarkerSpec` is one `visualization_msgs/Marker` as frozen, comparable data (tuples, not arrays),
so that "did this marker change?" is `==`. `MarkerStream` turns successive full sets of specs
into what to publish:

- a *key frame*: DELETEALL, then every marker (the first publication, then whenever one is due);
- otherwise a *delta*: only the markers that changed or appeared (same ns/id replaces) and a
  DELETE for each that disappeared; nothing at all when nothing changed.

The topic is latched with a history of `history_depth` messages (hexapod_msgs_py.qos.MARKERS_QOS).
A key frame is sent again before the deltas since the last one would push it out of that
history, and at least every `keyframe_period` seconds, so a late joiner that takes the whole
history rebuilds the current picture exactly, one with a shallower history has it complete at
the next key frame, and a recording can be replayed from any point a key frame apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field

#: Marker types by name -> visualization_msgs/Marker constants (the message's own numbering).
MARKER_TYPES = {"arrow": 0, "cube": 1, "sphere": 2, "cylinder": 3, "line_strip": 4, "line_list": 5,
                "cube_list": 6, "sphere_list": 7, "points": 8, "text": 9, "mesh": 10, "triangle_list": 11}
ADD, DELETE, DELETEALL = 0, 2, 3

Vec3 = tuple[float, float, float]
Rgba = tuple[float, float, float, float]


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: `kind` a MARKER_TYPES name; pose `position` [m] and `orientation` (x, y, z, w)
    in `frame_id`; `scale` [m] (meaning per type, as in visualization_msgs/Marker); `points` (N,3)
    in the marker's frame; `colors` per point (optional); `text` for text markers."""

    ns: str
    id: int
    kind: str
    frame_id: str
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    color: Rgba = (1.0, 1.0, 1.0, 1.0)
    points: tuple[Vec3, ...] = ()
    colors: tuple[Rgba, ...] = ()
    text: str = ""

    @property
    def key(self) -> tuple[str, int]:
        return (self.ns, self.id)


@dataclass(frozen=True)
class MarkerDelete:
    """Remove marker ns/id (DELETE), or every marker (DELETEALL, ns '' and id 0)."""

    ns: str
    id: int
    frame_id: str
    action: int = DELETE


def rounded(values, resolution: float) -> tuple[float, ...]:
    """Values snapped to a grid of `resolution` (so that sub-resolution noise is no change)."""
    return tuple(round(float(v) / resolution) * resolution for v in values)


@dataclass
class MarkerStream:
    """See the module text. `update(specs, now)` returns the list to publish (empty: nothing)."""

    frame_id: str
    history_depth: int = 10  # the topic's (hexapod_msgs_py.qos.MARKERS_QOS: why 10)
    keyframe_period: float = 60.0  # [s]
    sent: dict = field(default_factory=dict)
    deltas_since_keyframe: int = 0
    last_keyframe: float | None = None
    keyframes: int = 0
    _force: bool = False

    def request_keyframe(self) -> None:
        """The next update is a key frame (e.g. a new subscriber matched)."""
        self._force = True

    def update(self, specs: dict | list, now: float) -> list:
        """Full current set of specs (dict by key, or a list) at time `now` [s] -> what to publish."""
        current = specs if isinstance(specs, dict) else {s.key: s for s in specs}
        out: list = [s for k, s in current.items() if self.sent.get(k) != s]
        out += [MarkerDelete(k[0], k[1], self.sent[k].frame_id) for k in self.sent if k not in current]
        due = (self.last_keyframe is None or self._force or now - self.last_keyframe >= self.keyframe_period
               or (out and self.deltas_since_keyframe >= self.history_depth - 1))
        if due:
            self.sent = dict(current)
            self.deltas_since_keyframe = 0
            self.last_keyframe = now
            self.keyframes += 1
            self._force = False
            return [MarkerDelete("", 0, self.frame_id, DELETEALL), *current.values()]
        if out:
            self.sent = dict(current)
            self.deltas_since_keyframe += 1
        return out
