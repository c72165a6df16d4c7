"""Sandwich ingredients as free bodies on the table, and the Panda's weld grasp.

:func:`add_items` adds the four ingredients of ``models/{bread,mustard,lettuce,cheese}.sdf``
(primitive shapes, masses of real ingredients; the box-shaped ones -- bread, cheese and
the ARAT cube -- collide through small spheres, a grid on the bottom face and the top
corners, because Drake's point contact between two boxes reports a single point and a
resting box rocked and walked on it, see the model files) as free bodies, and one SAP
weld constraint per item between the Panda's hand and the item
(``MultibodyPlant.AddWeldConstraint``, added before ``Finalize``). The constraints start
inactive; :meth:`ItemSet.set_grasp` switches them in a plant Context with
``SetConstraintActiveStatus``. This needs a discrete SAP plant
(``discrete_contact_approximation`` "lagged" or "similar").

Why a weld and not finger contact: the Panda model's fingers are welded closed (it was
built to hold the calibration target), and a friction grasp of four different shapes
would need finger control and contact tuning for nothing this study measures. The weld
is switched on only when the tcp is at the item's grasp point (the item is not pulled
from afar: :class:`~reach_drake.systems.task_coordinator.TaskCoordinator` checks the tcp
is within ``grasp_tolerance`` first) and off once the item is a few millimetres above
the table, so the item's rest pose is the plant's own contact result, not a teleport.

The weld holds the item at ``X_HandItem`` (:func:`nominal_grasp_in_hand`): centred on
the tcp, upright when the gripper points straight down. Drake 1.51 cannot change a weld's
poses in the Context (only its active status), so the grasp pose is fixed at build time
and the task's PandaController points the gripper down (``approach_tilt`` = pi/2); the
item then tilts only by the IK's residual tilt (a soft cost) and settles flat when
released 2 cm above the table (the unit test measures where it comes to rest).

Collisions filtered (declared by :func:`filter_item_collisions`): items vs the Panda
(the held item sits between the fingers) and items vs the person's arm (the person's
grasp is judged kinematically from the pose sensor, as calibration reaches are). Items
keep contact with the table and with each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from .human import PACKAGE_NAME, TABLE_TOP_Z, register_models

#: The ingredients, in the task's order.
ITEM_NAMES: tuple[str, ...] = ("bread", "mustard", "lettuce", "cheese")

#: Half height [m] of each item (its body frame is at the shape's centre).
ITEM_HALF_HEIGHT = {"bread": 0.02, "mustard": 0.06, "lettuce": 0.025, "cheese": 0.015}

#: Starting spots (x, y) [m] on the table in W. Bread and cheese are near the person
#: (inside a typical participant's reach: the default participant's rest hand is at
#: (0.35, -0.24, 0.81), its straight-arm reach from the shoulder (0, -0.20, 1.05) about
#: 0.63 m); mustard and lettuce are beyond it (0.74-0.82 m from the shoulder).
ITEM_START_XY = {
    "bread": (0.42, -0.30),
    "mustard": (0.75, -0.05),
    "lettuce": (0.72, -0.45),
    "cheese": (0.48, -0.08),
}

#: Where a retrieved item is put down (the person's plate, left of the table centre,
#: away from the robot's paths): one spot per item.
PLATE_XY = {
    "bread": (0.36, 0.22),
    "mustard": (0.50, 0.30),
    "lettuce": (0.36, 0.36),
    "cheese": (0.50, 0.16),
}

ITEM_URL = f"package://{PACKAGE_NAME}/{{name}}.sdf"


def item_rest_position(name: str, xy, *, half_height: float | None = None) -> np.ndarray:
    """p_WItem (3,) of ``name`` resting upright on the table top at ``xy`` (``half_height``:
    its half height when it is not one of :data:`ITEM_HALF_HEIGHT`)."""
    h = ITEM_HALF_HEIGHT[name] if half_height is None else float(half_height)
    return np.array([xy[0], xy[1], TABLE_TOP_Z + h])


def nominal_grasp_in_hand(X_HandTcp: RigidTransform) -> RigidTransform:
    """X_HandItem: the item centred on the tcp, upright when the gripper points straight
    down (tcp z = -z_W; the task's PandaController config sets ``approach_tilt`` = pi/2).
    The item's yaw follows the hand's rotation about the vertical, which does not
    matter for an item standing on the table."""
    return X_HandTcp @ RigidTransform(RotationMatrix.MakeXRotation(np.pi), np.zeros(3))


@dataclass
class ItemSet:
    """The items added by :func:`add_items`: names, bodies and grasp constraints."""

    names: tuple[str, ...]
    instances: list  # ModelInstanceIndex per item
    bodies: list  # RigidBody per item
    constraints: list  # MultibodyConstraintId per item (hand-item weld)
    start_xy: dict = field(default_factory=lambda: dict(ITEM_START_XY))
    half_heights: dict = field(default_factory=lambda: dict(ITEM_HALF_HEIGHT))

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set_grasp(self, plant: MultibodyPlant, plant_context, held: int | None) -> None:
        """Activate the weld of item ``held`` (an index) and deactivate the others
        (None: hold nothing)."""
        for k, cid in enumerate(self.constraints):
            plant.SetConstraintActiveStatus(plant_context, cid, held == k)

    def grasped(self, plant: MultibodyPlant, plant_context) -> int | None:
        """Index of the item whose weld is active (None when none is)."""
        for k, cid in enumerate(self.constraints):
            if plant.GetConstraintActiveStatus(plant_context, cid):
                return k
        return None

    def place(self, plant: MultibodyPlant, plant_context, k: int, xy, *, z_lift: float = 0.0) -> None:
        """Put item k upright and still at ``xy`` on the table (z_lift above it): the
        experimenter setting the table before a condition, or the person putting a
        retrieved item on the plate."""
        name = self.names[k]
        p = item_rest_position(name, xy, half_height=self.half_heights[name]) + [0.0, 0.0, z_lift]
        plant.SetFreeBodyPose(plant_context, self.bodies[k], RigidTransform(p))
        plant.SetFreeBodySpatialVelocity(plant_context, self.bodies[k], _zero_velocity())

    def reset(self, plant: MultibodyPlant, plant_context) -> None:
        """Every item at its starting spot, nothing held."""
        self.set_grasp(plant, plant_context, None)
        for k, name in enumerate(self.names):
            self.place(plant, plant_context, k, self.start_xy[name])

    def positions(self, plant: MultibodyPlant, plant_context) -> np.ndarray:
        """p_WItem (K, 3) of every item."""
        return np.array([b.EvalPoseInWorld(plant_context).translation() for b in self.bodies])


def _zero_velocity():
    from pydrake.multibody.math import SpatialVelocity

    return SpatialVelocity(np.zeros(3), np.zeros(3))


def add_items(
    plant: MultibodyPlant,
    *,
    parser: Parser,
    hand_body,
    X_HandTcp: RigidTransform,
    names: tuple[str, ...] = ITEM_NAMES,
    start_xy: dict | None = None,
    half_heights: dict | None = None,
) -> ItemSet:
    """Adds the items as free bodies at their starting spots, each with an (inactive)
    weld to ``hand_body`` at :func:`nominal_grasp_in_hand`. Before ``Finalize``.

    Each item is the model ``models/{name}.sdf`` (body ``name``, frame at its centre).
    ``start_xy`` and ``half_heights`` (by name) default to the sandwich's
    :data:`ITEM_START_XY` and :data:`ITEM_HALF_HEIGHT`; other objects (the ARAT study's
    ``cube``) pass their own."""
    if plant.is_finalized():
        raise ValueError("add_items needs a plant that is not finalized yet")
    start_xy = dict(ITEM_START_XY if start_xy is None else start_xy)
    half_heights = dict(ITEM_HALF_HEIGHT if half_heights is None else half_heights)
    unknown = [n for n in names if n not in half_heights or n not in start_xy]
    if unknown:
        raise ValueError(f"add_items: unknown item {unknown[0]!r} (no start_xy / half_heights entry); "
                         f"known: {', '.join(sorted(set(half_heights) & set(start_xy)))}")
    register_models(parser)
    X_HandItem = nominal_grasp_in_hand(X_HandTcp)
    instances, bodies, constraints = [], [], []
    for name in names:
        (instance,) = parser.AddModelsFromUrl(ITEM_URL.format(name=name))
        body = plant.GetBodyByName(name, instance)
        plant.SetDefaultFloatingBaseBodyPose(body, RigidTransform(
            item_rest_position(name, start_xy[name], half_height=half_heights[name])))
        cid = plant.AddWeldConstraint(hand_body, X_HandItem, body, RigidTransform())
        instances.append(instance)
        bodies.append(body)
        constraints.append(cid)
    return ItemSet(names=tuple(names), instances=instances, bodies=bodies,
                   constraints=constraints, start_xy=start_xy, half_heights=half_heights)


def filter_item_collisions(plant: MultibodyPlant, scene_graph, items: ItemSet, *, others) -> None:
    """No contact between the items and the bodies of the model instances ``others``
    (the Panda, its target, the person's arm). After ``Finalize``."""
    item_geometries = plant.CollectRegisteredGeometries(items.bodies)
    other_geometries = plant.CollectRegisteredGeometries(
        [plant.get_body(b) for instance in others for b in plant.GetBodyIndices(instance)])
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(item_geometries, other_geometries))


__all__ = [
    "ITEM_NAMES", "ITEM_HALF_HEIGHT", "ITEM_START_XY", "PLATE_XY", "ItemSet", "add_items",
    "filter_item_collisions", "item_rest_position", "nominal_grasp_in_hand",
]
