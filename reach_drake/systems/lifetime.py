"""Releasing Diagrams that pydrake keeps alive (no Drake system here, only their lifetime)."""

from __future__ import annotations

import contextlib


def release_python_systems(diagram) -> int:
    """Drop what the Python-defined systems of ``diagram`` (recursively) refer to;
    returns how many systems were cleared. The Diagram must not be used afterwards.

    pydrake (measured with drake 1.51.1) never frees a Diagram that holds Python
    LeafSystems: the C++ side keeps their bound-method callbacks (calc functions, event
    handlers), which the garbage collector cannot see through (drake issue #22515), so
    the Diagram, its systems and everything they refer to stay alive for the rest of the
    process. In the ARAT study that is each participant's candidate pool and the
    BeliefSystem's and QueryPlanner's Belief workspaces: about 0.9 GB per participant
    with the shipped latent-64 bank (``--quick`` participant 1 with the full bank, run
    three times in one process: RSS 1.38, 2.32, 3.24 GB after each, with one more
    BeliefSystem, CandidatePool and four more Diagrams alive each time), which is how the
    full study reached 10.8 GB. Clearing the attribute dicts of this project's systems
    (``reach_drake.*`` classes; Python Diagrams such as HumanMotorController included)
    frees those; what stays per participant is the C++ side (plant, SceneGraph). Used by
    every loop that builds one Diagram per session: the ARAT and sandwich studies'
    participants and ``calibrate.run_session`` (``studies/diagram_real.py`` ran 20
    sessions per process and was killed for memory at 12.6 GB before it)."""
    from pydrake.systems.framework import Diagram

    cleared = 0
    stack, seen = [diagram], set()
    while stack:
        system = stack.pop()
        if id(system) in seen:
            continue
        seen.add(id(system))
        if isinstance(system, Diagram):
            stack.extend(system.GetSystems())
        attributes = getattr(system, "__dict__", None)
        if attributes and type(system).__module__.startswith("reach_drake."):
            attributes.clear()
            cleared += 1
    return cleared


@contextlib.contextmanager
def released_diagrams():
    """A list to append what built a Diagram (anything with a ``.diagram``); each one's
    Python systems are released (:func:`release_python_systems`) when the block ends,
    also when it raises. One home for the pattern every per-session loop uses::

        with released_diagrams() as held:
            built = build_diagram(...)
            held.append(built)
            ...
    """
    held: list = []
    try:
        yield held
    finally:
        for built in held:
            release_python_systems(built.diagram)
        held.clear()
