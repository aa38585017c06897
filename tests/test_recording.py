import re
import shutil
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rover.protocol import Telemetry
from rover.recording import (
    COLUMNS, RecordedFrame, RecordingError, RecordingWriter, format_general, read_recording,
)


def _real_rows(dataset_dir: Path, count: int) -> list[list[str]]:
    lines = (dataset_dir / "robot_log.csv").read_text().splitlines()
    return [line.split(";") for line in lines[1:count + 1]]


def _image_name(fields: list[str]) -> str:
    return fields[0].rsplit("/", 1)[-1]


def _copy_images(dataset_dir: Path, rows: list[list[str]], target: Path) -> None:
    (target / "IMG").mkdir(parents=True)
    for fields in rows:
        shutil.copy(dataset_dir / "IMG" / _image_name(fields), target / "IMG")


def test_reads_the_udacity_dataset_completely(dataset_dir):
    recording = read_recording(dataset_dir)
    assert recording.rows == 283
    assert len(recording.frames) == 283 and recording.skipped == []
    first = recording.frames[0]
    assert first.row == 2
    assert (first.x, first.y, first.yaw) == (99.66999, 85.58897, 56.82555)
    assert first.roll == 2.093137e-07 and first.brake == 1.0
    assert first.image_path == (dataset_dir / "IMG" / "robocam_2017_05_02_11_16_21_421.jpg").resolve()
    assert all(frame.image_path.is_file() for frame in recording.frames)
    assert [frame.row for frame in recording.frames] == list(range(2, 285))


def test_corrupt_copy_skips_exactly_the_bad_rows(dataset_dir, tmp_path):
    rows = _real_rows(dataset_dir, 14)
    _copy_images(dataset_dir, rows, tmp_path)
    name = [_image_name(fields) for fields in rows]
    lines = [";".join(COLUMNS)]
    lines.append(";".join(rows[0]))                                        # line 2: relative path, as shipped
    lines.append(";".join([f"C:\\Users\\x\\IMG\\{name[1]}", "0,2", "1", "0", "0,5",
                           "99,5", "85,25", "0,1", "56,75", "2,093137E-07"]))  # line 3: Windows path, decimal commas
    lines.append(";".join([str(tmp_path / "elsewhere" / "IMG" / name[2]), *rows[2][1:]]))  # line 4: absolute
    lines.append(";".join([*rows[3][:4], "___.01", *rows[3][5:]]))         # line 5: corrupt Speed
    lines.append(";".join([*rows[4][:2], "", *rows[4][3:]]))               # line 6: empty Throttle
    lines.append(";".join([*rows[5][:8], "NaN", rows[5][9]]))              # line 7: NaN Yaw
    lines.append(";".join(rows[6][:9]))                                    # line 8: too few fields
    lines.append(";".join([*rows[7], "extra"]))                            # line 9: too many fields
    (tmp_path / "IMG" / name[8]).unlink()
    lines.append(";".join(rows[8]))                                        # line 10: image missing
    lines.append(";".join([*rows[9][:5], "Infinity", *rows[9][6:]]))       # line 11: infinite X_Position
    lines.append("")                                                       # blank line: not a row
    lines.extend(";".join(fields) for fields in rows[10:14])               # lines 13-16: fine
    (tmp_path / "robot_log.csv").write_bytes("\r".join(lines).encode())

    recording = read_recording(tmp_path)

    reasons = {skip.row: skip.reason for skip in recording.skipped}
    assert sorted(reasons) == [5, 6, 7, 8, 9, 10, 11]
    assert reasons[5] == "Speed: malformed number '___.01'"
    assert reasons[6].startswith("Throttle:") and "empty" in reasons[6]
    assert reasons[7].startswith("Yaw:") and "'NaN'" in reasons[7]
    assert reasons[8] == "expected 10 fields, got 9"
    assert reasons[9] == "expected 10 fields, got 11"
    assert reasons[10] == f"image not found: {name[8]}"
    assert reasons[11].startswith("X_Position:")
    assert [frame.row for frame in recording.frames] == [2, 3, 4, 13, 14, 15, 16]
    assert recording.rows == 14
    windows = recording.frames[1]
    assert (windows.steering_angle, windows.speed, windows.x, windows.y, windows.yaw) == (0.2, 0.5, 99.5, 85.25, 56.75)
    assert windows.image_path == (tmp_path / "IMG" / name[1]).resolve()
    assert recording.frames[2].image_path == (tmp_path / "IMG" / name[2]).resolve()


def test_comma_variant_with_reordered_and_extra_columns(dataset_dir, tmp_path):
    rows = _real_rows(dataset_dir, 3)
    _copy_images(dataset_dir, rows, tmp_path)
    order = ["Yaw", "Path", "Note", *[c for c in COLUMNS if c not in ("Yaw", "Path")]]
    lines = [",".join(order)]
    for fields in rows:
        by_name = dict(zip(COLUMNS, fields)) | {"Note": "n"}
        lines.append(",".join(by_name[column] for column in order))
    lines.append(lines[-1].replace(rows[-1][8], "1,5"))  # a decimal comma cannot survive ',' separators
    (tmp_path / "robot_log.csv").write_bytes(("\r\n".join(lines) + "\r\n").encode())

    recording = read_recording(tmp_path)

    assert [frame.row for frame in recording.frames] == [2, 3, 4]
    assert recording.skipped[0].row == 5 and recording.skipped[0].reason == "expected 11 fields, got 12"
    assert recording.frames[0].yaw == float(rows[0][8]) and recording.frames[0].x == float(rows[0][5])


def test_missing_pieces_are_named(tmp_path):
    with pytest.raises(RecordingError, match="not found"):
        read_recording(tmp_path / "nowhere")
    with pytest.raises(RecordingError, match="robot_log.csv"):
        read_recording(tmp_path)
    (tmp_path / "robot_log.csv").write_text("")
    with pytest.raises(RecordingError, match="no usable header"):
        read_recording(tmp_path)
    (tmp_path / "robot_log.csv").write_text("Path;SteerAngle;Throttle\n")
    with pytest.raises(RecordingError, match="Brake, Speed, X_Position"):
        read_recording(tmp_path)


def _telemetry(frame: RecordedFrame) -> Telemetry:
    image = cv2.cvtColor(cv2.imread(str(frame.image_path)), cv2.COLOR_BGR2RGB)
    return Telemetry(
        steering_angle=frame.steering_angle, throttle=frame.throttle, brake=frame.brake, speed=frame.speed,
        x=frame.x, y=frame.y, pitch=frame.pitch, yaw=frame.yaw, roll=frame.roll, near_sample=False,
        picking_up=False, sample_count=6, samples_x=(), samples_y=(), image=image,
    )


def test_writer_round_trip(dataset_dir, tmp_path):
    source = read_recording(dataset_dir).frames[:6]
    stamp = datetime(2026, 12, 13, 23, 59, 59, 999_400)
    target = tmp_path / "run"
    with RecordingWriter(target) as writer:
        for index, frame in enumerate(source):
            raw = frame.image_path.read_bytes() if index % 2 == 0 else None
            writer.write(_telemetry(frame), stamp, jpeg=raw)  # all six in the same millisecond

    text = (target / "robot_log.csv").read_bytes().decode()
    assert text.startswith("Path;SteerAngle;Throttle;Brake;Speed;X_Position;Y_Position;Pitch;Yaw;Roll\n")
    assert "\r" not in text and text.count("\n") == 7
    assert text.split("\n")[1].startswith("IMG/robocam_2026_12_13_23_59_59_999.jpg;")  # relative to the folder
    assert "robocam_2026_12_14_00_00_00_004.jpg" in text

    back = read_recording(target)
    assert back.skipped == [] and len(back.frames) == 6
    assert len({frame.image_path for frame in back.frames}) == 6
    for index, (original, copy) in enumerate(zip(source, back.frames)):
        fields = ("steering_angle", "throttle", "brake", "speed", "x", "y", "pitch", "yaw", "roll")
        assert [getattr(copy, f) for f in fields] == [getattr(original, f) for f in fields]
        if index % 2 == 0:
            assert copy.image_path.read_bytes() == original.image_path.read_bytes()
        else:
            decoded = cv2.imread(str(copy.image_path)).astype(int)
            difference = np.abs(decoded - cv2.imread(str(original.image_path)).astype(int))
            assert decoded.shape == (160, 320, 3) and difference.mean() < 3.0


def test_writer_flushes_each_row(dataset_dir, tmp_path):
    frame = read_recording(dataset_dir).frames[0]
    writer = RecordingWriter(tmp_path / "run")
    writer.write(_telemetry(frame), datetime(2026, 1, 2, 3, 4, 5, 6000))
    assert len(read_recording(tmp_path / "run").frames) == 1  # readable before close
    writer.close()
    writer.close()
    with pytest.raises(ValueError, match="closed"):
        writer.write(_telemetry(frame), datetime(2026, 1, 2, 3, 4, 5, 7000))


def test_writer_refuses_a_non_empty_directory_unless_forced(dataset_dir, tmp_path):
    keep = tmp_path / "notes.txt"
    keep.write_text("mine")
    with pytest.raises(RecordingError, match=re.escape(str(tmp_path.resolve()))):
        RecordingWriter(tmp_path)
    assert not (tmp_path / "IMG").exists()
    frame = read_recording(dataset_dir).frames[0]
    with RecordingWriter(tmp_path, force=True) as writer:
        writer.write(_telemetry(frame), datetime(2026, 1, 2, 3, 4, 5))
    assert keep.read_text() == "mine"
    assert read_recording(tmp_path).rows == 1
    with pytest.raises(RecordingError, match="not a directory"):
        RecordingWriter(keep, force=True)


@pytest.mark.parametrize("value, text", [
    (0.0, "0"), (-0.0, "-0"), (1.0, "1"), (99.66999, "99.66999"), (2.093137e-07, "2.093137E-07"),
    (1e22, "1E+22"), (-15.0, "-15"),
])
def test_general_format(value, text):
    assert format_general(value) == text


def test_general_format_refuses_non_finite():
    with pytest.raises(ValueError, match="non-finite"):
        format_general(float("nan"))



encodable = st.characters(blacklist_categories=("Cs",))  # no lone surrogates: a file holds encoded text
field_text = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters=";\r\n"), max_size=12)


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(header=st.text(alphabet=encodable, max_size=80), body=st.binary(max_size=300),
       row=st.lists(field_text, min_size=10, max_size=10))
def test_any_csv_content_reads_or_raises_recording_error(tmp_path_factory, header, body, row):
    directory = tmp_path_factory.mktemp("fuzz")
    (directory / "robot_log.csv").write_bytes(header.encode("utf-8") + b"\n" + body)
    try:
        read_recording(directory)
    except RecordingError:
        pass
    (directory / "robot_log.csv").write_bytes((";".join(COLUMNS) + "\n" + ";".join(row) + "\n").encode("utf-8"))
    recording = read_recording(directory)
    assert recording.rows <= 1 and recording.frames == []  # no image exists, so nothing is usable
