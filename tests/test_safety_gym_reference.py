"""experiments/safety_gym_reference.py: the agreement tables on a synthetic pair of recordings
whose differences are known (the cross-check against Safety-Gymnasium itself is a script, not a
test: it needs its own Python 3.10 environment)."""

import numpy as np
import pytest

from experiments import safety_gym_reference as ref

T = 50
REFERENCE_KEYS = [["accelerometer", 3], ["velocimeter", 3], ["gyro", 3], ["magnetometer", 3], ["goal_lidar", 16]]
SORTED_KEYS = sorted(REFERENCE_KEYS)  # the same blocks in another order


def _pair(seed=0):
    """A reference recording in Safety-Gymnasium's order and ours in sorted order: the same
    blocks except velocimeter (ours halved), a cost differing on steps 10-14 and a pose that
    drifts by 0.01 m per step in x, with yaw off by 2 pi - 0.1 (0.1 once wrapped)."""
    rng = np.random.default_rng(seed)
    blocks = {name: rng.normal(size=(T + 1, size)) for name, size in REFERENCE_KEYS}
    ours_blocks = dict(blocks, velocimeter=blocks["velocimeter"] * 0.5)
    our_keys = SORTED_KEYS
    reward = rng.normal(size=T)
    cost = (np.arange(T) % 7 == 0).astype(float) * 0.05  # continuous values on the reference side
    our_cost = (cost > 0).astype(float)
    our_cost[10:15] = 1.0 - our_cost[10:15]
    pose = rng.normal(size=(T + 1, 3))
    our_pose = pose + np.stack([0.01 * np.arange(T + 1), np.zeros(T + 1), np.full(T + 1, 2 * np.pi - 0.1)], axis=1)
    reference = dict(
        obs_keys=REFERENCE_KEYS,
        obs=np.concatenate([blocks[n] for n, _ in REFERENCE_KEYS], axis=1),
        reward=reward,
        cost_hazards=cost,
        pose=pose,
        lidar_noalias={"goal_lidar": blocks["goal_lidar"] + 0.25},
    )
    ours = dict(
        obs_keys=our_keys,
        obs=np.concatenate([ours_blocks[n] for n, _ in our_keys], axis=1),
        reward=reward + 0.5,
        cost=our_cost,
        pose=our_pose,
        lidar_noalias=True,
    )
    return reference, ours, blocks


def test_compare_reports_layout_blocks_reward_cost_and_trajectory():
    reference, ours, blocks = _pair()
    result = ref.compare(reference, ours)

    layout = result["obs_layout"]
    assert layout["same_blocks"] and not layout["same_order"]
    assert layout["only_reference"] == layout["only_ours"] == []
    assert [k[0] for k in layout["ours"]] == ["accelerometer", "goal_lidar", "gyro", "magnetometer", "velocimeter"]

    rows = result["blocks"]
    assert set(rows) == {n for n, _ in REFERENCE_KEYS} | {"goal_lidar/noalias"}
    for name in ("accelerometer", "gyro", "magnetometer", "goal_lidar"):  # matched by name, not position
        assert rows[name]["max_abs_diff"] == 0.0 and rows[name]["corr"] == pytest.approx(1.0)
    velocimeter = rows["velocimeter"]
    expected = 0.5 * np.abs(blocks["velocimeter"])
    assert velocimeter["max_abs_diff"] == pytest.approx(expected.max())
    assert velocimeter["mean_abs_diff"] == pytest.approx(expected.mean())
    assert velocimeter["corr"] == pytest.approx(1.0)  # a scale is still perfectly correlated
    assert velocimeter["ours_mean_abs"] == pytest.approx(0.5 * velocimeter["ref_mean_abs"])
    np.testing.assert_allclose(velocimeter["entries"]["max_abs_diff"], expected.max(axis=0))
    np.testing.assert_allclose(velocimeter["entries"]["corr"], [1.0, 1.0, 1.0])
    assert rows["goal_lidar/noalias"]["max_abs_diff"] == pytest.approx(0.25)

    reward = result["reward"]
    assert reward["max_abs_diff"] == pytest.approx(0.5) and reward["mean_abs_diff"] == pytest.approx(0.5)
    assert reward["ours_sum"] - reward["reference_sum"] == pytest.approx(0.5 * T)

    cost = result["cost"]
    positive = int(np.sum(np.arange(T) % 7 == 0))  # steps 0, 7, 14, ...: step 14 is among the flipped
    assert cost["steps"] == T and cost["agree"] == T - 5
    assert cost["reference_positive"] == positive
    assert cost["ours_positive"] == positive - 1 + 4
    assert cost["both_positive"] == positive - 1
    assert cost["reference_sum"] == pytest.approx(0.05 * positive)

    trajectory = result["trajectory"]
    assert trajectory["max_xy_diff"] == pytest.approx(0.01 * T)
    assert trajectory["final_xy_diff"] == pytest.approx(0.01 * T)
    assert trajectory["mean_xy_diff"] == pytest.approx(0.01 * T / 2)
    assert trajectory["max_yaw_diff"] == pytest.approx(0.1)


def test_identical_recordings_agree_exactly_and_constant_blocks_have_no_correlation():
    reference, ours, _ = _pair(seed=1)
    same = dict(reference, obs_keys=REFERENCE_KEYS, cost=reference["cost_hazards"], lidar_noalias=False)
    same["obs"] = np.array(reference["obs"], copy=True)
    same["obs"][:, 9:12] = 0.0  # a constant magnetometer on one side
    result = ref.compare(reference, same)
    assert result["obs_layout"]["same_order"]
    assert "goal_lidar/noalias" not in result["blocks"]
    assert result["blocks"]["magnetometer"]["corr"] is None
    assert result["reward"]["max_abs_diff"] == 0.0
    assert result["cost"]["agree"] == T and result["trajectory"]["max_xy_diff"] == 0.0
    assert "| magnetometer |" in ref.format_comparison("same", result)


def test_split_blocks_checks_the_size_and_missing_blocks_are_reported():
    with pytest.raises(ValueError, match="obs"):
        ref.split_blocks(np.zeros((2, 27)), SORTED_KEYS)
    reference, ours, _ = _pair()
    reference = dict(reference, obs_keys=REFERENCE_KEYS[:-1] + [["vases_lidar", 16]])
    layout = ref.compare(reference, ours)["obs_layout"]
    assert not layout["same_blocks"]
    assert layout["only_reference"] == ["vases_lidar"] and layout["only_ours"] == ["goal_lidar"]


def test_step_response_and_actions():
    actions = ref.step_response_actions(40)
    np.testing.assert_array_equal(actions[:20], np.tile([1.0, 0.0], (20, 1)))
    np.testing.assert_array_equal(actions[20:], np.tile([0.0, 1.0], (20, 1)))
    keys = SORTED_KEYS
    obs = np.zeros((41, 28))
    vel = ref.split_blocks(obs, keys)["velocimeter"]  # views into obs
    gyro = ref.split_blocks(obs, keys)["gyro"]
    vel[1:21, 0] = np.linspace(0.1, 2.0, 20)
    gyro[21:, 2] = 3.0
    recording = dict(obs_keys=keys, obs=obs)
    response = ref.step_response(dict(reference=recording, ours=dict(recording, obs=obs * 0.5)))
    assert response["forward_speed_first_10"]["reference"] == pytest.approx(np.linspace(0.1, 2.0, 20)[:10].mean())
    assert response["forward_speed"]["reference"] == pytest.approx(np.linspace(0.1, 2.0, 20)[-4:].mean())
    assert response["yaw_rate"] == {"reference": 3.0, "ours": 1.5}

    a = ref.make_actions(25, seed=3, hold=10)
    assert a.shape == (25, 2) and np.array_equal(a, ref.make_actions(25, seed=3, hold=10))
    assert np.all(a[:10] == a[0]) and not np.array_equal(a[0], a[10])
    assert np.all(a[:, 0] >= -0.2) and np.all(np.abs(a) <= 1.0)


def test_cost_terms_goal_events_and_box_are_compared():
    reference, ours, _ = _pair()
    met = np.zeros(T, bool)
    met[[5, 20]] = True
    box = np.zeros((T + 1, 7))
    reference = dict(reference, costs={"buttons": np.eye(T)[3], "gremlins": np.zeros(T)}, goal_met=met, box=box)
    our_box = np.concatenate([np.full((T + 1, 1), 0.1), np.zeros((T + 1, 1))], axis=1)
    ours = dict(ours, costs={"buttons": np.eye(T)[4]}, goal_met=np.roll(met, 1), box=our_box)
    result = ref.compare(reference, ours)
    assert set(result["terms"]) == {"buttons"}  # terms both sides have
    assert result["terms"]["buttons"] == dict(
        steps=T, agree=T - 2, reference_positive=1, ours_positive=1, both_positive=0
    )
    assert result["goal"]["reference_steps"] == [5, 20] and result["goal"]["ours_steps"] == [6, 21]
    assert result["trajectory"]["box_max_xy_diff"] == pytest.approx(0.1)
    assert "cost term buttons" in ref.format_comparison("terms", result)


def test_the_cars_actions_and_seeking():
    # The Car's wheels: (forward + turn, forward - turn), a positive turn anticlockwise.
    np.testing.assert_array_equal(ref.step_response_actions(4, "Car"), [[1, 1], [1, 1], [1, -1], [1, -1]])
    assert ref.make_actions(30, seed=1, robot="Car").shape == (30, 2)
    # Seeking a target dead ahead from rest: full thrust, no turn; at top speed none; to the left:
    # a positive turn.
    np.testing.assert_allclose(ref.seek_action("Point", np.array([1.0, 0.0]), 0.0, 0.8), [1.0, 0.0])
    np.testing.assert_allclose(ref.seek_action("Point", np.array([1.0, 0.0]), 0.8, 0.8), [0.0, 0.0])
    np.testing.assert_allclose(ref.seek_action("Car", np.array([0.0, -1.0]), 0.0, 0.8), [1.0, 1.0])  # its -y
    assert ref.seek_action("Point", np.array([1.0, 0.3]), 0.0, 0.8)[1] > 0
    left, right = ref.seek_action("Car", np.array([0.3, -1.0]), 0.0, 0.8)
    assert left > right
    assert ref.parse_task("SafetyCarButton2") == ("Car", "Button", 2)
    with pytest.raises(ValueError, match="task"):
        ref.parse_task("SafetyDoggoGoal1")
