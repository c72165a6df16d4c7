"""Tests of reach_drake.systems.visualization: drawings, recording and offline HTML.

DRAKE_ALLOW_NETWORK=meshcat: Meshcat (localhost) is allowed, every other network use
is refused at once (``none`` would refuse Meshcat too). No Parser is needed here.
"""

import base64
import re

import numpy as np
import pytest
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from reach_drake.systems.visualization import (
    ReachabilityVisualizer,
    ReachEnvelope,
    ReachOutcomes,
    find_external_resources,
    p_bar_colors,
    save_recording,
    start_meshcat,
)

MAX_OUTCOMES = 4
NUM_TRIALS = 6


@pytest.fixture
def meshcat(monkeypatch):
    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "meshcat")
    return start_meshcat()


def _scene_commands(html: str) -> bytes:
    """The scene and animation that StaticHtml embeds as base64 msgpack blobs."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return b"".join(base64.b64decode(blob) for blob in blobs)


def test_start_meshcat_is_localhost_only(meshcat):
    assert meshcat.web_url().startswith("http://localhost:")


def test_records_session_into_self_contained_html(meshcat, tmp_path):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.01)
    plant.Finalize()
    meshcat_visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams()
    )
    viz = builder.AddSystem(ReachabilityVisualizer(meshcat=meshcat, max_outcomes=MAX_OUTCOMES))
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    viz_context = viz.GetMyMutableContextFromRoot(context)
    viz.query_position_input.FixValue(viz_context, np.full(3, np.nan))
    viz.outcomes_input.FixValue(viz_context, ReachOutcomes.empty())
    viz.envelope_input.FixValue(viz_context, ReachEnvelope.empty())

    meshcat_visualizer.StartRecording(set_transforms_while_recording=False)
    simulator.Initialize()
    rng = np.random.default_rng(0)
    p_W_envelope = rng.uniform(-0.4, 0.4, (300, 3)) + [0.3, -0.2, 1.0]
    p_W_queries = p_W_envelope[:NUM_TRIALS]
    for k in range(NUM_TRIALS):
        viz.query_position_input.FixValue(viz_context, p_W_queries[k])
        simulator.AdvanceTo(context.get_time() + 0.5)
        outcomes = ReachOutcomes(p_W_queries[: k + 1], np.arange(k + 1) % 2)
        viz.outcomes_input.FixValue(viz_context, outcomes)
        viz.envelope_input.FixValue(viz_context, ReachEnvelope(p_W_envelope, rng.random(300)))
        simulator.AdvanceTo(context.get_time() + 0.5)

    path = save_recording(meshcat_visualizer, meshcat, tmp_path / "session" / "rec.html")
    html = path.read_text(encoding="utf-8")
    commands = _scene_commands(html)

    root = b"/drake/reachability"
    assert root + b"/query" in commands
    for slot in range(MAX_OUTCOMES):
        assert root + b"/outcomes/%03d/reached" % slot in commands
        assert root + b"/outcomes/%03d/missed" % slot in commands
    # A fixed pool: six outcomes reuse four marker paths.
    assert root + b"/outcomes/%03d" % MAX_OUTCOMES not in commands
    # One envelope snapshot per change, and nothing beyond.
    for snapshot in range(NUM_TRIALS):
        assert root + b"/envelope/%03d" % snapshot in commands
    assert root + b"/envelope/%03d" % NUM_TRIALS not in commands
    assert b"set_animation" in commands
    animation = commands[commands.index(b"set_animation") :]
    assert root + b"/envelope/000" in animation and b".visible" in animation

    # Self-contained: meshcat.js is inlined and nothing is loaded from the network.
    assert find_external_resources(html) == []
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, re.IGNORECASE)
    assert not re.search(r"<link[^>]*\bhref\s*=\s*[\"']?https?:", html, re.IGNORECASE)


def _project(points, camera, target, fov_deg=75.0, aspect=1400 / 760):
    """Normalised image coordinates ([-1, 1] inside the view) of a z-up look-at camera
    with three.js's (Meshcat's) default vertical field of view."""
    camera, target = np.asarray(camera, float), np.asarray(target, float)
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = np.asarray(points, float) - camera
    depth = d @ forward
    assert np.all(depth > 0)
    t = np.tan(np.deg2rad(fov_deg) / 2)
    return np.stack([(d @ right) / (depth * t * aspect), (d @ up) / (depth * t)], axis=1)


def test_scene_camera_frames_person_table_and_panda(meshcat):
    from reach_drake.systems.visualization import SCENE_CAMERA_POSITION, SCENE_CAMERA_TARGET, set_scene_camera

    # head top, seat, table-top corners, Panda base and its top in the ready posture
    points = [(0, 0, 1.4), (0, 0, 0.45), (0.3, -0.75, 0.72), (1.2, -0.75, 0.72), (1.2, 0.45, 0.72),
              (0.3, 0.45, 0.72), (1.10, -0.20, 0.72), (1.10, -0.20, 1.40)]
    uv = _project(points, SCENE_CAMERA_POSITION, SCENE_CAMERA_TARGET)
    assert np.all(np.abs(uv) < 0.95), uv  # all in view
    span = uv.max(axis=0) - uv.min(axis=0)
    assert span[0] > 0.8 and span[1] > 1.0, span  # > 40% of the width, > 50% of the height
    set_scene_camera(meshcat)
    commands = _scene_commands(meshcat.StaticHtml())
    assert b"/Cameras/default" in commands  # the saved page opens with this view


def test_find_external_resources_flags_network_tags():
    html = '<script src="https://cdn.example/x.js"></script><img src="local.png">'
    assert find_external_resources(html) == ['<script src="https://cdn.example/x.js']
    assert find_external_resources('<link href="//cdn.example/a.css">') != []


def test_inputs_are_validated_with_clear_errors(meshcat):
    with pytest.raises(ValueError, match="outcomes must be 0 or 1"):
        ReachOutcomes(np.zeros((1, 3)), [2])
    with pytest.raises(ValueError, match="2 positions but 1 outcomes"):
        ReachOutcomes(np.zeros((2, 3)), [1])
    with pytest.raises(ValueError, match=r"p_bar must lie in \[0, 1\]; got 1.5"):
        ReachEnvelope(np.zeros((1, 3)), [1.5])
    with pytest.raises(ValueError, match="max_outcomes"):
        ReachabilityVisualizer(meshcat=meshcat, max_outcomes=0)


def test_p_bar_colors_run_red_to_green():
    rgb = p_bar_colors(np.array([0.0, 0.5, 1.0]))
    assert rgb.shape == (3, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0] > rgb[1, 0]  # p = 0: red
    assert rgb[1, 2] > rgb[0, 2]  # p = 1: green
