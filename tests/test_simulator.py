"""RoverSim: wire payloads, command handling, pickup timing and freeze, determinism (sim-facts §3, §5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover.protocol import TELEMETRY_FIELDS, parse_telemetry
from rover.sim.simulator import CommandDropped, RoverSim, Sample, parse_dotnet_float
from rover.sim.world import flat_world


@pytest.fixture(scope="module")
def world():
    return flat_world()


@pytest.fixture
def sim(world):
    sim = RoverSim(world)
    sim.reset(seed=3)
    return sim


def data(throttle="0", brake="0", steer="0", **extra):
    return {"throttle": throttle, "brake": brake, "steering_angle": steer, **extra}


def place_sample_ahead(sim, distance):
    """Put the first sample ``distance`` m ahead of the rover origin, on its heading."""
    yaw = math.radians(sim.body.yaw)
    sample = sim.samples[0]
    sample.x = sim.body.x + distance * math.cos(yaw)
    sample.z = sim.body.z + distance * math.sin(yaw)
    sim._update_near_sample()


def test_telemetry_is_the_wire_dict_with_string_values_in_order(sim):
    telemetry, _, _, _, info = sim.step("manual", {})
    assert list(telemetry) == [*TELEMETRY_FIELDS, "time"]
    assert all(isinstance(v, str) for v in telemetry.values())
    assert telemetry["position"] == "100.0000;100.0000"
    assert telemetry["time"] == "0.0400" and info["time"] == pytest.approx(0.04)
    parsed = parse_telemetry(telemetry)
    assert parsed.sample_count == 6 and len(parsed.samples_x) == 6
    assert telemetry["samples_x"].count(";") == 5 and not telemetry["samples_x"].endswith(";")


def test_culture_de_writes_decimal_commas(world):
    sim = RoverSim(world, culture="de")
    telemetry, _ = sim.reset(seed=0)
    assert telemetry["position"] == "100,0000;100,0000"
    assert parse_telemetry(telemetry).x == pytest.approx(100.0)


def test_command_is_stored_until_the_next_steer_clamped_and_echoed(sim):
    sim.step("data", data(throttle="1", steer="20"))
    for _ in range(20):
        telemetry, *_ = sim.step("manual", {})
    assert telemetry["steering_angle"] == "15.0000" and telemetry["throttle"] == "1.0000"
    assert float(telemetry["speed"]) > 0.5


def test_brake_is_optional(sim):
    telemetry, *_ = sim.step("data", {"throttle": "0.5", "steering_angle": "0"})
    assert telemetry is not None and telemetry["brake"] == "0.0000"


@pytest.mark.parametrize("payload", [
    {"throttle": 0.2, "brake": "0", "steering_angle": "0"},  # a JSON number, not a string
    data(throttle="nan"),
    data(inset_image1="not base64!"),
    {"throttle": "0.2"},  # steering_angle missing
    "not an object",
])
def test_commands_the_simulator_throws_on_are_dropped_and_counted(sim, payload):
    telemetry, _, _, _, info = sim.step("data", payload)
    assert telemetry is None and info["dropped_commands"] == 1
    assert sim.applied.throttle == 0.0


@pytest.mark.parametrize("inset, accepted", [
    ("QUJD", True), ("QUI=", True), ("QQ==", True),
    ("QU JD", True), ("QUJD\n", True),  # Convert.FromBase64String skips whitespace
    ("QUJD====", False), ("QUJD=", False), ("QU=D", False), ("QUJ", False), ("QUJ*", False), ("QUJDé", False),
])
def test_inset_images_are_checked_by_the_dotnet_base64_rules(sim, inset, accepted):
    telemetry, _, _, _, info = sim.step("data", data(inset_image1=inset))
    assert (telemetry is not None) == accepted and info["dropped_commands"] == (0 if accepted else 1)


def test_float_parse_follows_the_culture():
    assert parse_dotnet_float("0.25", "en") == 0.25
    assert parse_dotnet_float("0,25", "de") == 0.25
    assert parse_dotnet_float("0.2", "de") == 2.0  # "." is de's group separator
    assert parse_dotnet_float("-1e-2", "en") == -0.01
    for bad in ("nan", "", "1.2.3", "0.2x", "--1"):
        with pytest.raises(CommandDropped):
            parse_dotnet_float(bad, "en")


def test_unknown_events_get_no_reply_and_change_nothing(sim):
    before = sim.time
    telemetry, _, _, _, info = sim.step("get_samples", {})
    assert telemetry is None and sim.time == before and info["ignored_events"] == 1


def test_pickup_takes_ten_seconds_then_count_drops_and_picking_up_clears_a_frame_later(sim):
    place_sample_ahead(sim, 0.85)
    assert sim.step("manual", {})[0]["near_sample"] == "1"
    started = sim.time
    telemetry, *_ = sim.step("pickup", {})
    assert telemetry["picking_up"] == "1" and telemetry["speed"] == "0.0000"
    sim.step("data", data(throttle="1"))  # stored, applied only after the pickup
    history = []
    while sim.time - started < 11:
        telemetry, *_ = sim.step("manual", {})
        history.append((sim.time - started, telemetry))
    drop = next(t for t, tel in history if tel["sample_count"] == "5")
    clear = next(t for t, tel in history if tel["picking_up"] == "0")
    assert drop == pytest.approx(10.0, abs=0.1)
    assert clear == pytest.approx(drop + sim.frame_dt)
    during = [tel for t, tel in history if t < drop]
    assert all(tel["throttle"] == "0.0000" and tel["near_sample"] == "1" for tel in during)
    moved = [tel for t, tel in history if 3.0 < t < 6.0][0]
    assert moved["samples_x"] != history[0][1]["samples_x"]  # the sample rides the arm
    after = [tel for t, tel in history if t > drop]
    assert after[0]["near_sample"] == "0"
    assert float(after[-1]["speed"]) > 0  # the stored throttle is applied once the pickup ends


def test_pickup_away_from_a_sample_freezes_the_rover_for_good(sim):
    telemetry, _, terminated, _, _ = sim.step("pickup", {})
    assert telemetry["picking_up"] == "1" and terminated
    sim.step("data", data(throttle="1"))
    for _ in range(400):
        telemetry, _, terminated, _, _ = sim.step("manual", {})
    assert telemetry["picking_up"] == "1" and telemetry["position"] == "100.0000;100.0000" and terminated


def test_near_sample_is_the_capsule_rule(sim):
    place_sample_ahead(sim, 0.8435 + 0.55)
    assert sim.near_sample
    place_sample_ahead(sim, 0.8435 + 0.62)
    assert not sim.near_sample


def test_samples_are_drawn_from_the_spawn_points_in_selection_order(world):
    sim = RoverSim(world)
    sim.reset(seed=5)
    spawns = {tuple(p) for p in world.spawn_points}
    assert len({(s.x, s.z) for s in sim.samples}) == 6
    assert all((s.x, s.z) in spawns for s in sim.samples)
    assert all(0.14 <= s.size <= 0.20 for s in sim.samples)
    assert isinstance(sim.samples[0], Sample)


def test_fixed_turn_event_turns_clockwise(sim):
    yaw = sim.body.yaw
    sim.step("fixed_turn", {"angle": "90"})
    for _ in range(60):
        sim.step("manual", {})
    assert (yaw - sim.body.yaw) % 360 == pytest.approx(90.0, abs=1e-6)


def rollout(world, seed):
    sim = RoverSim(world)
    telemetry, _ = sim.reset(seed=seed)
    trace = [telemetry]
    for i in range(150):
        steer = str(15 * math.sin(i / 10))
        telemetry, *_ = sim.step("data", data(throttle="0.6", steer=steer))
        trace.append(telemetry)
    return trace


def test_same_seed_same_trajectory_and_different_seed_differs(world):
    assert rollout(world, 11) == rollout(world, 11)
    assert rollout(world, 11)[0]["yaw"] != rollout(world, 12)[0]["yaw"]


def test_step_before_reset_is_refused(world):
    with pytest.raises(RuntimeError):
        RoverSim(world).step("manual", {})


def test_a_frozen_view_reuses_its_frame_and_a_moving_one_renders_anew(sim):
    place_sample_ahead(sim, 0.85)
    sim.step("pickup", {})
    first, *_ = sim.step("manual", {})
    frame = sim.last_frame
    second, *_ = sim.step("manual", {})  # the body is frozen by the pickup, the sample still on the ground
    assert sim.last_frame is frame and second["image"] == first["image"]
    assert np.array_equal(frame, sim.render())
    while sim.pickup is not None:
        sim.step("manual", {})
    moved, *_ = sim.step("data", data(throttle="1"))
    assert sim.last_frame is not frame and moved["image"] != first["image"]
    assert np.array_equal(sim.last_frame, sim.render())


def test_a_late_event_lets_its_wait_pass_under_the_old_command_first(world):
    """Real time as Unity keeps it: the time a reply was late passes before the command takes effect."""
    prompt, late = RoverSim(world), RoverSim(world)
    for sim in (prompt, late):
        sim.reset(seed=1)
        sim.step("data", data(throttle="1"))
    prompt.step("data", data(brake="1"))
    late.step("data", data(brake="1"), late=0.5)
    assert late.time == pytest.approx(prompt.time + 0.5)
    assert late.body.horizontal_speed > prompt.body.horizontal_speed  # still accelerating for those 0.5 s
    with pytest.raises(ValueError, match="late"):
        late.step("data", data(), late=-0.1)


def test_a_sample_rock_on_the_ground_lifts_the_wheel_over_it_until_it_is_picked_up(sim):
    """Samples are physical rocks (sim-facts §3): with one under the front right wheel the telemetry shows the
    rover nose up and right side up; once it is collected the rover stands level again."""
    yaw = math.radians(sim.body.yaw)
    ahead, right = sim.params.wheel_ahead, sim.params.track / 2
    sample = sim.samples[0]
    sample.x = sim.body.x + ahead * math.cos(yaw) + right * math.sin(yaw)
    sample.z = sim.body.z + ahead * math.sin(yaw) - right * math.cos(yaw)
    telemetry = parse_telemetry(sim.step("data", data())[0])
    assert 1.0 < 360.0 - telemetry.pitch < 10.0 and 1.0 < telemetry.roll < 10.0
    sample.stage = "collected"
    telemetry = parse_telemetry(sim.step("data", data())[0])
    assert min(telemetry.pitch, 360.0 - telemetry.pitch) < 0.5 and min(telemetry.roll, 360.0 - telemetry.roll) < 0.5
