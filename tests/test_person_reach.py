"""The person reaches for a point: posture choice within the TRUE capability, a physical
attempt in the plant, success judged from the PoseSensor (FK of the measured posture),
as the task coordinator judges retrieval attempts."""

import numpy as np
import pytest
from reach_drake.systems.parsing import make_parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from reach_drake.body import choose_posture, hand_positions_np
from reach_drake.scenario import ParticipantConfig, make_participant
from reach_drake.systems.human import add_human_arm, add_participant, add_table
from reach_drake.systems.sensors import PoseSensor

TOLERANCE = 0.05  # m, TaskConfig.reach_tolerance


def _attempt(profile, q_target, seconds=2.0):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.004,
                                                      discrete_contact_approximation="lagged"), builder)
    parser = make_parser(plant)
    human = add_human_arm(plant, parser=parser)
    add_table(plant, parser=parser)
    plant.Finalize()
    parts = add_participant(builder, plant=plant, instance=human, profile=profile)
    tension = builder.AddSystem(ConstantVectorSource([profile.band.tension]))
    builder.Connect(tension.get_output_port(), parts.band.tension_input)
    target = builder.AddSystem(ConstantVectorSource(np.asarray(q_target, dtype=float)))
    builder.Connect(target.get_output_port(), parts.controller.target_input)
    sensor = builder.AddSystem(PoseSensor(period=1 / 30, noise_std_deg=2.5, latency=0.1, seed=3))
    builder.Connect(plant.get_state_output_port(human), sensor.state_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), human, profile.band.rest)
    samples = []
    sensor_context = sensor.GetMyContextFromRoot(context)
    for t in np.arange(0.04, seconds + 1e-9, 0.04):
        simulator.AdvanceTo(t)
        if t > seconds - 0.4:  # the last hold_time, as the coordinator averages
            samples.append(sensor.measured_q_output.Eval(sensor_context).copy())
    mean = np.mean(samples, axis=0)
    return hand_positions_np(mean[None], body=profile.body)[0]


@pytest.fixture(scope="module")
def profile():
    return make_participant(ParticipantConfig(source="population", index=0))[0]


def test_a_reachable_item_is_reached(profile):
    goal = np.array([0.42, -0.30, 0.79])  # above the bread's starting spot
    choice = choose_posture(profile, goal, q_from=profile.band.rest)
    assert choice.reachable
    hand = _attempt(profile, choice.q)
    assert np.linalg.norm(hand - goal) <= TOLERANCE


def test_an_item_beyond_reach_is_missed(profile):
    goal = np.array([0.75, -0.05, 0.87])  # above the mustard's starting spot, 0.8 m away
    choice = choose_posture(profile, goal, q_from=profile.band.rest)
    assert not choice.reachable and choice.hand_error_m > TOLERANCE
    hand = _attempt(profile, choice.q)
    assert np.linalg.norm(hand - goal) > TOLERANCE
