"""TaskCoordinator as a state machine, driven port by port (no plant)."""

import numpy as np
from pydrake.systems.analysis import Simulator

from reach_drake.systems.task_coordinator import (
    R_ATTEMPTS, R_FAILS, R_MOVED, R_SUCCESS, TaskConfig, TaskCoordinator,
)

REST = np.deg2rad([10.0, 10.0, 0.0, 95.0])
Q_STAR = np.deg2rad([20.0, 40.0, 0.0, 60.0])
ITEM = np.array([0.5, -0.2, 0.75])
TARGET_GOAL = np.array([0.4, -0.2, 0.80])
HOME = np.array([0.8, -0.2, 1.2])


def _make(items=1):
    goal = ITEM + [0.0, 0.0, 0.02 + 0.03]

    def fk(q):  # the hand is at the goal only in posture Q_STAR
        return goal if np.allclose(q, Q_STAR, atol=1e-3) else goal + [0.3, 0.0, 0.0]

    system = TaskCoordinator(config=TaskConfig(), conditions=[0], item_names=["bread"][:items],
                             item_half_heights=[0.02], rest=REST, home_p_W=HOME,
                             choose_posture=lambda g: Q_STAR, hand_position=fk,
                             strength_upper=np.full(4, 50.0), strength_lower=np.full(4, -50.0))
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    fixed = {"calibration_done": [1.0], "calibration_panda_command": np.zeros(4),
             "calibration_human_target": REST, "measured_q": REST, "presenting": [0.0],
             "ik_success": [1.0], "command_id": [0.0], "placement": np.zeros(6),
             "item_positions": ITEM, "tcp_position": HOME, "human_actuation": [10.0, 0, 0, 0]}
    ports = {}
    for name, value in fixed.items():
        ports[name] = system.GetInputPort(name)
        ports[name].FixValue(context, np.asarray(value, dtype=float))
    return system, simulator, context, ports


def _run_until(simulator, context, system, phase, limit=20.0, each=None):
    while system.phase(context) != phase:
        assert context.get_time() < limit, f"stuck in {system.phase(context)}"
        simulator.AdvanceTo(context.get_time() + 0.04)
        if each:
            each()


def test_left_item_one_failed_then_one_successful_attempt():
    system, simulator, context, ports = _make()
    _run_until(simulator, context, system, "plan")
    request = system.placement_request_output.Eval(context)
    np.testing.assert_allclose(request[:3], ITEM + [0, 0, 0.05])  # the item's hand goal
    ports["placement"].FixValue(context, np.r_[0.0, request[:3], 1.0, request[4]])  # leave it
    _run_until(simulator, context, system, "attempt")
    np.testing.assert_allclose(system.human_target_output.Eval(context), Q_STAR)
    _run_until(simulator, context, system, "rest")  # judged: measured still at rest -> failed
    ports["measured_q"].FixValue(context, Q_STAR)   # the next attempt gets there
    _run_until(simulator, context, system, "done")
    (row,) = system.records(context)
    assert row[R_MOVED] == 0 and row[R_ATTEMPTS] == 2 and row[R_FAILS] == 1 and row[R_SUCCESS] == 1
    assert system.scene(context)[2] == 1  # retrieved: onto the plate


def test_moved_item_is_grasped_only_at_the_item_and_released_lowered():
    system, simulator, context, ports = _make()
    _run_until(simulator, context, system, "plan")
    request = system.placement_request_output.Eval(context)
    ports["placement"].FixValue(context, np.r_[1.0, TARGET_GOAL, 1.0, request[4]])
    held_at = {}

    def robot():  # the Panda arrives wherever it is sent; the tcp is where it was sent
        command = system.panda_command_output.Eval(context)
        ports["command_id"].FixValue(context, [command[3]])
        ports["presenting"].FixValue(context, [1.0])
        ports["tcp_position"].FixValue(context, command[:3])
        held = system.scene(context)[0]
        held_at.setdefault(held, command[:3].copy())

    ports["measured_q"].FixValue(context, Q_STAR)
    _run_until(simulator, context, system, "done", each=robot)
    np.testing.assert_allclose(held_at[0], ITEM, atol=1e-9)  # weld on with the tcp at the item
    (row,) = system.records(context)
    assert row[R_MOVED] == 1 and row[R_SUCCESS] == 1
    assert system.scene(context)[0] == -1  # released
