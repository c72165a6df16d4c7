"""Tests of reach_drake.systems.sensors.PoseSensor (no models are parsed here)."""

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from reach_drake.systems.human import add_human_arm, human_joints
from reach_drake.systems.sensors import PoseSensor


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    """Lets Drake build a PackageMap (see tests/test_human.py)."""
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


RATES = np.array([0.1, -0.2, 0.3, 0.4])  # rad/s


def ramp_diagram(sensor: PoseSensor, *, duration=2.0, log_period=0.001):
    """state(t) = (RATES t, 0): each joint angle is a ramp, so a sample names its time."""
    builder = DiagramBuilder()
    x = np.concatenate([RATES, np.zeros(4)])
    ramp = PiecewisePolynomial.FirstOrderHold([0.0, duration], np.stack([0 * x, duration * x], axis=1))
    source = builder.AddSystem(TrajectorySource(ramp))
    builder.AddSystem(sensor)
    builder.Connect(source.get_output_port(), sensor.state_input)
    logger = LogVectorOutput(sensor.measured_q_output, builder, log_period)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return diagram, simulator, logger


def run(sensor, *, duration=2.0, seed=None):
    diagram, simulator, logger = ramp_diagram(sensor, duration=duration)
    if seed is not None:
        sensor.set_seed(sensor.GetMyMutableContextFromRoot(simulator.get_mutable_context()), seed)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    log = logger.FindLog(simulator.get_context())
    return log.sample_times(), log.data().T


def test_output_is_the_sample_from_latency_ago_at_the_camera_rate():
    sensor = PoseSensor(noise_std_deg=0.0)
    assert sensor.period == pytest.approx(1 / 30) and sensor.latency == pytest.approx(0.1)
    t, y = run(sensor)
    for time in (0.05, 0.52, 1.234, 1.91):  # between ticks (a publish at a tick precedes its update)
        i = int(np.searchsorted(t, time))
        k = np.floor(t[i] / sensor.period + 1e-9)  # samples so far: 0 .. k
        sampled_at = max(k * sensor.period - sensor.latency, 0.0)  # before: the first
        np.testing.assert_allclose(y[i], RATES * sampled_at, atol=1e-9)
    # Piecewise constant: at most one new value per period.
    changes = np.count_nonzero(np.any(np.diff(y, axis=0) != 0, axis=1))
    assert changes <= int(2.0 / sensor.period) + 1


def test_zero_latency_and_rounding_to_whole_periods():
    sensor = PoseSensor(noise_std_deg=0.0, latency=0.0, period=0.05)
    t, y = run(sensor, duration=1.0)
    i = int(np.searchsorted(t, 0.72))
    np.testing.assert_allclose(y[i], RATES * 0.70, atol=1e-9)
    assert PoseSensor(latency=0.07, period=0.05).latency == pytest.approx(0.05)


def test_noise_is_gaussian_with_the_requested_std_and_reproducible():
    sensor = PoseSensor(noise_std_deg=2.5, latency=0.0, period=0.01)
    t, y = run(sensor, duration=20.0, seed=11)
    ticks = np.arange(1, 1999) * 0.01
    idx = np.searchsorted(t, ticks + 0.005)
    noise = y[idx] - RATES * ticks[:, None]
    assert np.abs(noise.mean(axis=0)).max() < np.deg2rad(0.3)
    np.testing.assert_allclose(noise.std(axis=0), np.deg2rad(2.5), rtol=0.08)
    assert abs(np.corrcoef(noise[:-1, 0], noise[1:, 0])[0, 1]) < 0.1  # white

    _, again = run(PoseSensor(noise_std_deg=2.5, latency=0.0, period=0.01), duration=20.0, seed=11)
    np.testing.assert_array_equal(again, y)
    _, other = run(PoseSensor(noise_std_deg=2.5, latency=0.0, period=0.01), duration=20.0, seed=12)
    assert not np.array_equal(other, y)


def test_reads_the_human_from_a_plant_state_port():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=0.004)
    plant.AddRigidBody("box", plant.AddModelInstance("box"), SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    instance = add_human_arm(plant)
    plant.Finalize()
    indices = [j.position_start() for j in human_joints(plant, instance)]
    sensor = builder.AddSystem(
        PoseSensor(noise_std_deg=0.0, latency=0.0, state_size=plant.num_multibody_states(), position_indices=indices)
    )
    builder.Connect(plant.get_state_output_port(), sensor.state_input)
    builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(4))).get_output_port(),
                    plant.get_actuation_input_port(instance))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    q = np.deg2rad([20, 30, -10, 45])
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), instance, q)
    diagram.ExecuteInitializationEvents(context)
    np.testing.assert_allclose(sensor.measured_q_output.Eval(sensor.GetMyContextFromRoot(context)), q)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"period": 0.0}, "period"),
        ({"noise_std_deg": -1.0}, "noise_std_deg"),
        ({"latency": -0.1}, "latency"),
        ({"seed": 1.5}, "seed"),
        ({"position_indices": [0, 1, 2]}, "position_indices"),
        ({"position_indices": [0, 1, 2, 8]}, "position_indices"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PoseSensor(**kwargs)
