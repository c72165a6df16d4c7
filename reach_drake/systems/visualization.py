"""Meshcat drawings of a reachability session, and saving it as one offline HTML file.

:class:`ReachabilityVisualizer` draws the current query (a marker at the hand position
the person is asked to reach), the outcomes so far (green: reached, red: missed) and
the estimated envelope (a point cloud of the hand positions of predicted-reachable
configurations, coloured by the posterior mean reachability p_bar).

Meshcat recordings animate transforms and properties, never ``SetObject``
(DRAKE_NOTES). So every marker is created once, at initialization, from a fixed pool
of paths, and drawn by animating its transform and ``visible`` with
``time_in_recording`` = the context time. A new envelope is a point cloud at a new
path (``SetObject`` cannot be animated) whose ``visible`` is switched on when the
previous one is switched off; there is a fixed number of such snapshot paths.

:func:`start_meshcat` opens Meshcat on localhost only; :func:`save_recording` stops and
publishes a recording and writes ``Meshcat.StaticHtml()`` (meshcat.js inlined) to a
file that opens in a browser with no network.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem

_log = logging.getLogger(__name__)

REACHED_RGBA = Rgba(0.1, 0.8, 0.2, 1.0)
MISSED_RGBA = Rgba(0.9, 0.1, 0.1, 1.0)
QUERY_RGBA = Rgba(1.0, 0.85, 0.0, 0.8)

#: The view a recording opens with (Drake's z-up world frame) [m]: from the person's
#: right side, a little in front and above, looking at the middle of the scene (the seated person at
#: the origin, the table top around x = 0.75, the Panda's base at x = 1.10), close
#: enough that person, table and Panda fill most of a 1400x760 page.
SCENE_CAMERA_TARGET = (0.55, -0.15, 0.85)
SCENE_CAMERA_POSITION = (0.35, -1.35, 1.45)


@dataclass(frozen=True)
class ReachOutcomes:
    """Reach attempts so far: hand positions p_W (K, 3) [m] and outcomes y (K,),
    1 = reached, 0 = missed, oldest first. Holds read-only copies."""

    p_W: np.ndarray
    y: np.ndarray

    def __post_init__(self):
        # Private read-only copies: the visualizer compares against what it drew.
        p_W = np.array(self.p_W, dtype=float).reshape(-1, 3)
        y = np.array(self.y, dtype=float).reshape(-1)
        if len(p_W) != len(y):
            raise ValueError(f"ReachOutcomes: {len(p_W)} positions but {len(y)} outcomes")
        if not np.all(np.isfinite(p_W)):
            raise ValueError(f"ReachOutcomes: non-finite position in {p_W}")
        if not np.all((y == 0) | (y == 1)):
            raise ValueError(f"ReachOutcomes: outcomes must be 0 or 1; got {y}")
        for name, array in (("p_W", p_W), ("y", y)):
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @staticmethod
    def empty() -> "ReachOutcomes":
        return ReachOutcomes(np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.y)


@dataclass(frozen=True)
class ReachEnvelope:
    """An estimated envelope: hand positions p_W (P, 3) [m] of configurations and
    their posterior mean reachability p_bar (P,) in [0, 1]. Holds read-only copies."""

    p_W: np.ndarray
    p_bar: np.ndarray

    def __post_init__(self):
        p_W = np.array(self.p_W, dtype=float).reshape(-1, 3)
        p_bar = np.array(self.p_bar, dtype=float).reshape(-1)
        if len(p_W) != len(p_bar):
            raise ValueError(f"ReachEnvelope: {len(p_W)} positions but {len(p_bar)} p_bar")
        if not np.all(np.isfinite(p_W)):
            raise ValueError("ReachEnvelope: non-finite hand position")
        if not np.all((p_bar >= 0) & (p_bar <= 1)):
            bad = p_bar[~((p_bar >= 0) & (p_bar <= 1))][0]
            raise ValueError(f"ReachEnvelope: p_bar must lie in [0, 1]; got {bad}")
        for name, array in (("p_W", p_W), ("p_bar", p_bar)):
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @staticmethod
    def empty() -> "ReachEnvelope":
        return ReachEnvelope(np.zeros((0, 3)), np.zeros(0))


def p_bar_colors(p_bar: np.ndarray) -> np.ndarray:
    """RGB (3, P) uint8 for p_bar in [0, 1]: red (0) -> yellow (0.5) -> green (1)."""
    p = np.clip(np.asarray(p_bar, dtype=float), 0.0, 1.0)
    red = np.clip(2.0 * (1.0 - p), 0.0, 1.0)
    green = np.clip(2.0 * p, 0.0, 1.0) * 0.8
    blue = np.full_like(p, 0.1)
    return np.round(255 * np.stack([red, green, blue])).astype(np.uint8)


class ReachabilityVisualizer(LeafSystem):
    """Draws the query, the outcomes and the envelope of a session in Meshcat.

    .. pydrake_system::

        name: ReachabilityVisualizer
        input_ports:
        - query_position
        - outcomes
        - envelope

    - ``query_position`` (3,): p_W of the hand target of the current query [m]; NaN
      hides the marker (no query in progress).
    - ``outcomes`` (abstract :class:`ReachOutcomes`): all attempts so far. The most
      recent ``max_outcomes`` are shown.
    - ``envelope`` (abstract :class:`ReachEnvelope`): the current estimate; points
      with p_bar below ``min_p_bar`` are not drawn.

    Every port may be left unconnected (that layer is then not drawn). Drawing runs
    on a periodic publish event (``publish_period``) and on forced publishes, and
    touches Meshcat only for a layer whose input changed. Like Drake's
    MeshcatVisualizer, the system remembers what it has sent to Meshcat (the scene
    is a side effect, not simulation state); an initialization event deletes
    ``prefix`` and recreates the marker pool.

    Meshcat paths (under ``/drake/<prefix>``): ``query``; ``outcomes/NNN`` with
    children ``reached`` and ``missed`` (NNN < max_outcomes, reused round-robin);
    ``envelope/NNN`` (NNN < max_envelope_snapshots; when exhausted, the last one is
    overwritten, which the recording then shows for all its frames).
    """

    def __init__(
        self,
        *,
        meshcat: Meshcat,
        prefix: str = "reachability",
        publish_period: float = 0.1,
        max_outcomes: int = 64,
        max_envelope_snapshots: int = 64,
        marker_radius: float = 0.035,
        query_radius: float = 0.05,
        point_size: float = 0.025,
        min_p_bar: float = 0.5,
    ):
        super().__init__()
        for name, value in (
            ("publish_period", publish_period), ("marker_radius", marker_radius),
            ("query_radius", query_radius), ("point_size", point_size),
        ):  # fmt: skip
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ReachabilityVisualizer: {name} must be > 0; got {value!r}")
        for name, value in (
            ("max_outcomes", max_outcomes),
            ("max_envelope_snapshots", max_envelope_snapshots),
        ):
            if int(value) != value or value < 1:
                raise ValueError(
                    f"ReachabilityVisualizer: {name} must be a positive integer; got {value!r}"
                )
        if not 0 <= min_p_bar <= 1:
            raise ValueError(
                f"ReachabilityVisualizer: min_p_bar must be in [0, 1]; got {min_p_bar!r}"
            )
        self._meshcat = meshcat
        self._prefix = prefix.rstrip("/")
        self._max_outcomes = int(max_outcomes)
        self._max_snapshots = int(max_envelope_snapshots)
        self._marker_radius = marker_radius
        self._query_radius = query_radius
        self._point_size = point_size
        self._min_p_bar = min_p_bar

        self.query_position_input = self.DeclareVectorInputPort("query_position", 3)
        self.outcomes_input = self.DeclareAbstractInputPort(
            "outcomes", AbstractValue.Make(ReachOutcomes.empty())
        )
        self.envelope_input = self.DeclareAbstractInputPort(
            "envelope", AbstractValue.Make(ReachEnvelope.empty())
        )
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._draw)
        self.DeclareForcedPublishEvent(self._draw)
        self._reset_bookkeeping()

    # ------------------------------------------------------------------- paths
    @property
    def query_path(self) -> str:
        return f"{self._prefix}/query"

    def outcome_path(self, slot: int) -> str:
        return f"{self._prefix}/outcomes/{slot:03d}"

    def envelope_path(self, snapshot: int) -> str:
        return f"{self._prefix}/envelope/{snapshot:03d}"

    # ----------------------------------------------------------------- events
    def _reset_bookkeeping(self):
        self._drawn_query: np.ndarray | None = None
        self._drawn_outcomes = ReachOutcomes.empty()
        self._drawn_envelope: ReachEnvelope | None = None
        self._num_snapshots = 0
        self._warned_snapshots = False

    def _initialize(self, context):
        t = context.get_time()
        self._reset_bookkeeping()
        self._meshcat.Delete(self._prefix)
        self._meshcat.SetObject(self.query_path, Sphere(self._query_radius), QUERY_RGBA)
        self._meshcat.SetProperty(self.query_path, "visible", False, time_in_recording=t)
        for slot in range(self._max_outcomes):
            path = self.outcome_path(slot)
            self._meshcat.SetObject(f"{path}/reached", Sphere(self._marker_radius), REACHED_RGBA)
            self._meshcat.SetObject(f"{path}/missed", Sphere(self._marker_radius), MISSED_RGBA)
            self._meshcat.SetProperty(path, "visible", False, time_in_recording=t)

    def _draw(self, context):
        t = context.get_time()
        if self.query_position_input.HasValue(context):
            self._draw_query(t, self.query_position_input.Eval(context))
        if self.outcomes_input.HasValue(context):
            self._draw_outcomes(t, self.outcomes_input.Eval(context))
        if self.envelope_input.HasValue(context):
            self._draw_envelope(t, self.envelope_input.Eval(context))

    # ---------------------------------------------------------------- drawing
    def _draw_query(self, t: float, p_W: np.ndarray):
        drawn = self._drawn_query
        if drawn is not None and np.array_equal(p_W, drawn, equal_nan=True):
            return
        self._drawn_query = np.array(p_W, copy=True)
        visible = bool(np.all(np.isfinite(p_W)))
        if visible:
            self._meshcat.SetTransform(self.query_path, RigidTransform(p_W), time_in_recording=t)
        self._meshcat.SetProperty(self.query_path, "visible", visible, time_in_recording=t)

    def _draw_outcomes(self, t: float, outcomes: ReachOutcomes):
        if not isinstance(outcomes, ReachOutcomes):
            raise TypeError(
                f"ReachabilityVisualizer: `outcomes` must hold a ReachOutcomes; got "
                f"{type(outcomes).__name__}"
            )
        drawn = self._drawn_outcomes
        n_old = len(drawn)
        appended = (
            len(outcomes) >= n_old
            and np.array_equal(outcomes.p_W[:n_old], drawn.p_W)
            and np.array_equal(outcomes.y[:n_old], drawn.y)
        )
        if appended and len(outcomes) == n_old:
            return
        if appended:
            first = n_old
        else:  # a different history (e.g. a new participant): redraw from scratch
            for slot in range(min(n_old, self._max_outcomes)):
                self._meshcat.SetProperty(
                    self.outcome_path(slot), "visible", False, time_in_recording=t
                )
            first = 0
        first = max(first, len(outcomes) - self._max_outcomes)
        for k in range(first, len(outcomes)):
            path = self.outcome_path(k % self._max_outcomes)
            reached = bool(outcomes.y[k] == 1)
            mc = self._meshcat
            mc.SetTransform(path, RigidTransform(outcomes.p_W[k]), time_in_recording=t)
            mc.SetProperty(f"{path}/reached", "visible", reached, time_in_recording=t)
            mc.SetProperty(f"{path}/missed", "visible", not reached, time_in_recording=t)
            mc.SetProperty(path, "visible", True, time_in_recording=t)
        self._drawn_outcomes = outcomes

    def _draw_envelope(self, t: float, envelope: ReachEnvelope):
        if not isinstance(envelope, ReachEnvelope):
            raise TypeError(
                f"ReachabilityVisualizer: `envelope` must hold a ReachEnvelope; got "
                f"{type(envelope).__name__}"
            )
        drawn = self._drawn_envelope
        if drawn is not None and (
            envelope is drawn
            or (
                np.array_equal(envelope.p_W, drawn.p_W)
                and np.array_equal(envelope.p_bar, drawn.p_bar)
            )
        ):
            return
        if drawn is None and len(envelope.p_bar) == 0:
            self._drawn_envelope = envelope  # nothing to show yet
            return
        keep = envelope.p_bar >= self._min_p_bar
        cloud = PointCloud(int(np.count_nonzero(keep)), Fields(BaseField.kXYZs | BaseField.kRGBs))
        cloud.mutable_xyzs()[:] = envelope.p_W[keep].T
        cloud.mutable_rgbs()[:] = p_bar_colors(envelope.p_bar[keep])
        if self._num_snapshots < self._max_snapshots:
            snapshot = self._num_snapshots
            self._num_snapshots += 1
            if snapshot > 0:
                self._meshcat.SetProperty(
                    self.envelope_path(snapshot - 1), "visible", False, time_in_recording=t
                )
            path = self.envelope_path(snapshot)
            self._meshcat.SetObject(path, cloud, self._point_size)
            # Hidden from the start of the recording until now.
            self._meshcat.SetProperty(path, "visible", False, time_in_recording=0.0)
            self._meshcat.SetProperty(path, "visible", True, time_in_recording=t)
        else:
            if not self._warned_snapshots:
                _log.warning(
                    "ReachabilityVisualizer: all %d envelope snapshots used; the last one "
                    "is overwritten from now on (the recording shows only its final value)",
                    self._max_snapshots,
                )
                self._warned_snapshots = True
            self._meshcat.SetObject(
                self.envelope_path(self._max_snapshots - 1), cloud, self._point_size
            )
        self._drawn_envelope = envelope


def set_scene_camera(meshcat: Meshcat, *, position=SCENE_CAMERA_POSITION,
                     target=SCENE_CAMERA_TARGET) -> None:
    """Point ``meshcat``'s camera at the scene (``Meshcat.SetCameraPose``); a saved
    recording (``StaticHtml``) opens with this view."""
    meshcat.SetCameraPose(np.asarray(position, dtype=float), np.asarray(target, dtype=float))


def start_meshcat(*, port: int | None = None) -> Meshcat:
    """A Meshcat server listening on localhost only (MeshcatParams' default host is
    '*', every interface). ``port`` None picks a free one in 7000-7099."""
    return Meshcat(MeshcatParams(host="localhost", port=port))


_EXTERNAL_RESOURCE = re.compile(
    r"<(?:script|link|img|iframe)\b[^>]*\b(?:src|href)\s*=\s*[\"']?(?:https?:)?//[^\"'\s>]*",
    re.IGNORECASE,
)


def find_external_resources(html: str) -> list[str]:
    """The HTML tags that would load a resource over the network (script, link, img
    or iframe with an http(s) or protocol-relative src/href)."""
    return _EXTERNAL_RESOURCE.findall(html)


def save_recording(visualizer: MeshcatVisualizer | None, meshcat: Meshcat, path) -> Path:
    """Stops and publishes the recording, then writes ``meshcat.StaticHtml()`` to
    ``path`` (parent folders created) and returns the path.

    ``visualizer`` is the MeshcatVisualizer whose ``StartRecording`` began the
    recording (None: the recording was started on ``meshcat`` directly). The file
    inlines meshcat.js and the scene; a warning is logged if it would still load
    anything from the network.
    """
    if visualizer is None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    else:
        visualizer.StopRecording()
        visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    external = find_external_resources(html)
    if external:
        _log.warning("save_recording: %s loads network resources: %s", path, external[:5])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html, encoding="utf-8")
    return path
