import base64
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover.protocol import (
    MAX_ABS_VALUE, TELEMETRY_FIELDS, Command, Telemetry, TelemetryError, encode_command, format_n2, format_n4,
    parse_general_number, parse_number, parse_telemetry,
)
from rover.recording import frame_telemetry, read_recording

SAMPLES = ((97.44, 104.56, 109.78), (74.65, 80.78, 89.84))


@pytest.fixture(scope="module")
def frames(dataset_dir):
    return read_recording(dataset_dir).frames[::40]


def _payload(frame, culture="en", samples=SAMPLES) -> dict:
    """A telemetry message as the simulator would send it for a recorded frame."""
    return frame_telemetry(frame, frame.image_path.read_bytes(), list(zip(*samples)), culture)


@pytest.fixture(scope="module")
def payload(frames):
    return _payload(frames[1])


@pytest.mark.parametrize("culture", ["en", "de"])
def test_parses_every_field_of_real_frames(frames, culture):
    for frame in frames:
        data = _payload(frame, culture)
        if culture == "de":
            assert "," in data["position"] and "." not in data["position"]
        telemetry = parse_telemetry(data)
        for name in ("steering_angle", "throttle", "brake", "speed", "x", "y", "yaw", "roll", "pitch"):
            expected = float(f"{getattr(frame, name):.4f}")  # what N4 keeps
            if name in ("pitch", "yaw", "roll"):
                expected %= 360.0
            assert getattr(telemetry, name) == expected, name
        assert (telemetry.near_sample, telemetry.picking_up, telemetry.sample_count) == (False, False, 3)
        assert telemetry.samples_x == SAMPLES[0] and telemetry.samples_y == SAMPLES[1]
        expected_image = cv2.cvtColor(cv2.imread(str(frame.image_path)), cv2.COLOR_BGR2RGB)
        assert telemetry.image.dtype == np.uint8 and telemetry.image.shape == expected_image.shape
        # Chroma upsampled by replication, not cv2's interpolation: differences at colour edges only.
        difference = np.abs(telemetry.image.astype(np.int16) - expected_image)
        assert difference.mean() < 0.5 and np.count_nonzero(difference) < 0.2 * difference.size
        assert telemetry.time is None


def test_literal_simulator_strings(payload):
    data = payload | {
        "steering_angle": "-15.0000", "speed": "-0.0000", "position": "99.6700;85.5890", "pitch": "-0.0053",
        "yaw": "360.0000", "roll": "359,9802", "near_sample": "1", "picking_up": "1", "sample_count": "6",
        "samples_x": "97,44;104,56", "samples_y": "74,65;80,78", "time": "12.5000",
    }
    telemetry = parse_telemetry(data)
    assert telemetry.steering_angle == -15.0
    assert telemetry.speed == 0.0 and math.copysign(1, telemetry.speed) == -1
    assert (telemetry.x, telemetry.y) == (99.67, 85.589)
    assert telemetry.pitch == pytest.approx(359.9947) and telemetry.yaw == 0.0 and telemetry.roll == 359.9802
    assert telemetry.near_sample and telemetry.picking_up and telemetry.sample_count == 6
    assert telemetry.samples_x == (97.44, 104.56) and telemetry.samples_y == (74.65, 80.78)
    assert telemetry.time == 12.5


def test_group_separators_in_both_cultures(payload):
    telemetry = parse_telemetry(payload | {"position": "1,234.5678;1.234,5678", "samples_x": "1,234.50",
                                           "samples_y": "1.234,50"})
    assert (telemetry.x, telemetry.y) == (1234.5678, 1234.5678)
    assert telemetry.samples_x == (1234.5,) and telemetry.samples_y == (1234.5,)


@pytest.mark.parametrize("text, value", [
    ("99.6700", 99.67), ("99,6700", 99.67), ("1,234.5678", 1234.5678), ("1.234,5678", 1234.5678),
    ("-0.0000", 0.0), ("360.0000", 360.0), ("1 234,5678", 1234.5678), ("1\u00a0234,5678", 1234.5678),
    ("1'234.5678", 1234.5678), ("\u22120.5000", -0.5), ("1,234", 1.234), ("1.234", 1.234),
    ("1,234,567.0000", None), ("999,999.9999", 999999.9999), ("2.093137E-07", 2.093137e-07),
])
def test_parse_number_cultures(text, value):
    if value is None:
        with pytest.raises(ValueError, match="out of range"):
            parse_number(text)
    else:
        assert parse_number(text) == value


@pytest.mark.parametrize("text", [
    "", " ", "abc", "1,2,3", "1,234,5678", "1.234.5", "1,,2", "--1", "1e", ",", ".", "NaN", "nan", "inf",
    "-Infinity", "1e400", "0x10", "1_000", "\u0661\u0662", "1" * 65,
])
def test_parse_number_rejects(text):
    with pytest.raises(ValueError):
        parse_number(text)


def test_empty_sample_lists(payload):
    telemetry = parse_telemetry(payload | {"samples_x": "", "samples_y": "", "sample_count": "0"})
    assert telemetry.samples_x == () and telemetry.samples_y == () and telemetry.sample_count == 0


def test_sample_lists_follow_every_change_of_the_field(payload):
    """Parsed sample lists are cached by their text: a changed text is parsed anew, a bad one fails every time."""
    first = parse_telemetry(payload | {"samples_x": "97.44;104.56", "samples_y": "74.65;80.78", "sample_count": "2"})
    picked = parse_telemetry(payload | {"samples_x": "104.56", "samples_y": "80.78", "sample_count": "1"})
    again = parse_telemetry(payload | {"samples_x": "97.44;104.56", "samples_y": "74.65;80.78", "sample_count": "2"})
    assert first.samples_x == again.samples_x == (97.44, 104.56) and picked.samples_x == (104.56,)
    assert first.samples_y == again.samples_y == (74.65, 80.78) and picked.samples_y == (80.78,)
    for _ in range(2):
        with pytest.raises(TelemetryError, match="samples_y"):
            parse_telemetry(payload | {"samples_y": "74.65;x"})


def _truncated_jpeg(payload):
    raw = base64.b64decode(payload["image"])
    return base64.b64encode(raw[: len(raw) // 2]).decode()


def _small_jpeg():
    ok, buffer = cv2.imencode(".jpg", np.zeros((50, 100, 3), np.uint8))
    return base64.b64encode(buffer.tobytes()).decode()


def _png():
    ok, buffer = cv2.imencode(".png", np.zeros((160, 320, 3), np.uint8))
    return base64.b64encode(buffer.tobytes()).decode()


MALFORMED = [
    ("speed", "fast"), ("speed", "NaN"), ("yaw", "nan"), ("roll", "inf"), ("throttle", "-Infinity"),
    ("brake", ""), ("speed", 1.0), ("steering_angle", None), ("steering_angle", ["0"]),
    ("position", "99.67"), ("position", "1;2;3"), ("position", [99.67, 85.59]), ("position", "abc;85.0000"),
    ("position", "99999999.0000;1.0000"), ("speed", "1,000,000,000.0000"), ("yaw", "1000.0000"),
    ("pitch", "-400.0000"), ("near_sample", "2"), ("near_sample", True), ("picking_up", "yes"),
    ("sample_count", "1.5"), ("sample_count", "-1"), ("sample_count", 6),
    ("samples_x", [97.44]), ("samples_x", "97.44;abc"), ("samples_y", "74.65"), ("samples_x", None),
    ("samples_x", ";".join(["1.00"] * 1001)), ("time", "-1.0000"), ("time", "soon"), ("time", 3.5),
    ("image", "!!!not base64!!!"), ("image", ""), ("image", 123), ("image", "QUJD"), ("image", None),
]


@pytest.mark.parametrize("name, value", MALFORMED)
def test_malformed_field_is_named(payload, name, value):
    with pytest.raises(TelemetryError) as caught:
        parse_telemetry(payload | {name: value})
    assert caught.value.field == name
    assert name in str(caught.value)


@pytest.mark.parametrize("name, make", [("image", _truncated_jpeg), ("image", lambda p: _small_jpeg()),
                                        ("image", lambda p: _png())])
def test_bad_images_are_named(payload, name, make):
    with pytest.raises(TelemetryError) as caught:
        parse_telemetry(payload | {name: make(payload)})
    assert caught.value.field == "image"


@pytest.mark.parametrize("name", TELEMETRY_FIELDS)
def test_missing_field_is_named(payload, name):
    data = dict(payload)
    del data[name]
    with pytest.raises(TelemetryError) as caught:
        parse_telemetry(data)
    assert caught.value.field == name and "missing" in caught.value.reason


@pytest.mark.parametrize("data", [None, [], "telemetry", 42])
def test_non_object_payload(data):
    with pytest.raises(TelemetryError) as caught:
        parse_telemetry(data)
    assert caught.value.field == "<payload>"


NUMBER_ALPHABET = "0123456789,.-+eE '\u00a0\u2212naif"
anything = st.one_of(
    st.text(), st.text(alphabet=NUMBER_ALPHABET), st.integers(), st.floats(), st.booleans(), st.none(),
    st.binary(), st.lists(st.text(max_size=5), max_size=3), st.dictionaries(st.text(max_size=3), st.text(max_size=3)),
)


@given(st.one_of(st.text(), st.text(alphabet=NUMBER_ALPHABET)))
def test_parse_number_raises_only_value_error(text):
    for parse in (parse_number, parse_general_number):
        try:
            value = parse(text)
        except ValueError:
            continue
        assert math.isfinite(value) and abs(value) <= MAX_ABS_VALUE


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture], max_examples=150)
@given(name=st.sampled_from((*TELEMETRY_FIELDS, "time")), value=anything)
def test_one_random_field_is_accepted_or_named(payload, name, value):
    try:
        telemetry = parse_telemetry(payload | {name: value})
    except TelemetryError as exc:
        assert exc.field == name or (name == "samples_x" and exc.field == "samples_y")
    else:
        assert isinstance(telemetry, Telemetry)


@settings(max_examples=150)
@given(st.dictionaries(st.sampled_from((*TELEMETRY_FIELDS, "time", "other")), anything))
def test_random_payloads_raise_only_telemetry_error(data):
    try:
        parse_telemetry(data)
    except TelemetryError as exc:
        assert exc.field in (*TELEMETRY_FIELDS, "time")


@given(st.from_regex(r"[+-]?[0-9]{1,12}\.[0-9]{1,12}", fullmatch=True))
def test_plain_decimals_parse_as_through_the_culture_rules(text):
    """Padding sends a plain decimal through the general culture regex instead of the direct float()."""
    try:
        direct = parse_number(text)
    except ValueError as exc:
        with pytest.raises(ValueError, match="out of range"):
            parse_number(f" {text} ")
        assert "out of range" in str(exc)
    else:
        assert parse_number(f" {text} ") == direct


@given(st.floats(min_value=-MAX_ABS_VALUE, max_value=MAX_ABS_VALUE), st.sampled_from(["en", "de"]))
def test_n4_round_trip(value, culture):
    text = format_n4(value, culture)
    assert abs(parse_number(text) - value) <= 5e-5 * (1 + 1e-9)
    assert abs(parse_number(format_n2(value, culture)) - value) <= 5e-3 * (1 + 1e-9)


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=-20, max_value=20))
def test_encode_command_yields_parsable_strings(throttle, steer):
    command = Command(throttle=throttle, brake=0.0, steer=steer)
    if not math.isfinite(throttle) or abs(throttle) > MAX_ABS_VALUE:
        with pytest.raises(ValueError, match="throttle"):
            encode_command(command)
        return
    event, values = encode_command(command, "aW5zZXQ=", "")
    assert event == "data"
    assert all(isinstance(v, str) for v in values.values())
    assert abs(parse_number(values["throttle"]) - throttle) <= 5e-5 * (1 + 1e-9)
    assert abs(parse_number(values["steering_angle"]) - steer) <= 5e-5 * (1 + 1e-9)
    assert parse_number(values["brake"]) == 0.0
    assert values["inset_image1"] == "aW5zZXQ="


def test_encode_command_pickup_and_bad_values():
    assert encode_command(Command(pickup=True)) == ("pickup", {})
    assert encode_command(Command(np.float32(0.25), np.int64(1), -15))[1]["throttle"] == "0.2500"
    for bad in (Command(steer=float("nan")), Command(brake=float("inf")), Command(throttle=True),
                Command(throttle="0.2")):
        with pytest.raises(ValueError):
            encode_command(bad)
    with pytest.raises(ValueError, match="inset_image2"):
        encode_command(Command(), "", b"bytes")



def test_replies_follow_the_culture_the_telemetry_was_written_in():
    from rover.protocol import position_culture
    from rover.sim.simulator import parse_dotnet_float

    assert position_culture("99,6700;85,5890") == "de"
    assert position_culture("99.6700;85.5890") == "en"
    assert position_culture("1,234.5678;85.5890") == "en"
    _, payload = encode_command(Command(throttle=0.2, brake=1.0, steer=-12.5), culture="de")
    assert payload["throttle"] == "0,2000"
    # read back the way the simulator's float.Parse does on a German machine
    assert parse_dotnet_float(payload["throttle"], "de") == pytest.approx(0.2)
    assert parse_dotnet_float(payload["steering_angle"], "de") == pytest.approx(-12.5)
    with pytest.raises(ValueError, match="culture"):
        encode_command(Command(), culture="fr")


def test_controller_answers_a_german_simulator_in_its_culture():
    from rover.config import Config
    from rover.controller import Controller
    from rover.sim.simulator import RoverSim
    from rover.sim.world import flat_world

    sim = RoverSim(flat_world(), culture="de")
    telemetry, _ = sim.reset(seed=0)
    controller = Controller(Config())
    for _ in range(30):
        event, reply = controller.handle(telemetry)
        assert event != "data" or "," in reply["throttle"]
        telemetry, *_ = sim.step(event, reply)
    assert sim.dropped_commands == 0
    assert float(telemetry["throttle"].replace(",", ".")) <= 1.0  # 0,2 read as 0.2, not 2000
