"""Mapping metrics and the inset images, on small hand-computed maps."""

from __future__ import annotations

import base64
import io

import cv2
import numpy as np
import pytest
import simplejpeg
from PIL import Image

from rover.config import Config
from rover.perception import Perceiver, Pose, WorldMap
from rover.recording import read_recording
from rover.supporting_functions import (
    InsetRenderer, StripJpegEncoder, create_output_images, encode_jpeg_b64, inset_image1, inset_image2,
    load_ground_truth, located_samples, map_metrics, navigable_cells, rocks_located,
)


def small_map() -> tuple[np.ndarray, np.ndarray]:
    """A 4x4 map: navigable evidence in 4 cells (one of them beaten by obstacle evidence)."""
    image = np.zeros((4, 4, 3), np.uint8)
    image[0, 0, 2] = 10  # navigable, truly navigable
    image[0, 1, 2] = 200  # navigable, truly navigable
    image[1, 1, 2] = 5  # navigable, NOT truly navigable
    image[2, 2, 2], image[2, 2, 0] = 3, 9  # obstacle wins: not counted
    image[3, 3, 0] = 50  # obstacle only
    truth = np.zeros((4, 4), np.uint8)
    truth[0, 0] = truth[0, 1] = truth[2, 2] = truth[3, 0] = truth[3, 3] = 255  # 5 navigable cells
    return image, truth


def test_metrics_match_hand_computation():
    image, truth = small_map()
    assert navigable_cells(image).sum() == 3
    metrics = map_metrics(image, truth)
    assert metrics.mapped_pct == pytest.approx(100 * 2 / 5)  # 2 of the 5 true cells found
    assert metrics.fidelity_pct == pytest.approx(100 * 2 / 3)  # 2 of the 3 claimed cells right


def test_metrics_accept_a_three_channel_ground_truth_and_an_empty_map():
    image, truth = small_map()
    assert map_metrics(image, np.dstack([truth] * 3)) == map_metrics(image, truth)
    empty = map_metrics(np.zeros_like(image), truth)
    assert empty.mapped_pct == 0.0 and empty.fidelity_pct == 0.0


def test_navigable_ties_go_to_navigable():
    image = np.zeros((1, 2, 3), np.uint8)
    image[0, 0, 2] = image[0, 0, 0] = 7
    image[0, 1, 0] = 7
    assert navigable_cells(image).tolist() == [[True, False]]


def test_rocks_located_within_three_metres():
    samples = [(10.0, 10.0), (50.0, 50.0), (80.0, 20.0)]
    detections = [(12.9, 10.0), (50.0, 53.0), (0.0, 0.0)]  # 2.9 m: located; exactly 3 m: not (strict <)
    assert located_samples(detections, samples).tolist() == [True, False, False]
    assert rocks_located(detections, samples) == 1
    assert rocks_located([], samples) == 0
    assert rocks_located(detections, []) == 0


def decode(b64: str) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)


def pictures(insets: tuple[str, ...]) -> list[bytes]:
    """The pixels base64 JPEG insets decode to (what the simulator shows; the bytes may differ)."""
    return [decode(inset).tobytes() for inset in insets]


def decoders(b64: str) -> list[np.ndarray]:
    """A base64 JPEG decoded as RGB by libjpeg-turbo through OpenCV, Pillow and simplejpeg (the last
    without fancy upsampling, the first two with it)."""
    raw = base64.b64decode(b64)
    return [cv2.cvtColor(cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB),
            np.asarray(Image.open(io.BytesIO(raw)).convert("RGB")),
            simplejpeg.decode_jpeg(raw, colorspace="RGB", fastupsample=True)]


def same_picture(got: str, want: str) -> bool:
    return all(np.array_equal(a, b) for a, b in zip(decoders(got), decoders(want)))


def strip_changes(previous: np.ndarray | None, rgb: np.ndarray) -> list[bool]:
    """Per 16-row strip of ``rgb``: whether it differs from ``previous`` (all, for no or another picture)."""
    strips = range(0, len(rgb), 16)
    if previous is None or previous.shape != rgb.shape:
        return [True for _ in strips]
    return [not np.array_equal(previous[top:top + 16], rgb[top:top + 16]) for top in strips]


def test_strip_encoder_gives_encode_jpeg_b64s_pictures_on_a_drive(dataset_dir, ground_truth_path):
    """Map insets of 60 real frames of the Udacity dataset, mapped and drawn as the controller does:
    each decodes, in three decoders, to the very pixels of encode_jpeg_b64's JPEG, and most are
    spliced from a few re-encoded strips (restart markers), not encoded whole."""
    config = Config()
    perceiver, world = Perceiver(config.perception, config.mapping), WorldMap(200, config.mapping)
    renderer = InsetRenderer(load_ground_truth(ground_truth_path), prerender_metrics=True)
    encoder, spliced, previous = StripJpegEncoder(), 0, None
    for i, frame in enumerate(read_recording(dataset_dir).frames[100:160]):
        image = cv2.cvtColor(cv2.imread(str(frame.image_path)), cv2.COLOR_BGR2RGB)
        world.add(perceiver.perceive(image, Pose(frame.x, frame.y, frame.yaw, frame.pitch, frame.roll)))
        map_image, navigable = world.image_with_navigable()
        inset = renderer.inset1(map_image, mission_time=0.04 * i, metrics=renderer.metrics(map_image, navigable))
        got, want = encoder.encode(inset, strip_changes(previous, inset)), encode_jpeg_b64(inset)
        previous = inset
        assert same_picture(got, want), i
        spliced += b"\xff\xdd" in base64.b64decode(got)[:700]  # a restart interval in the headers
    assert spliced >= 50


def test_render_redraws_the_map_inset_where_it_changed_as_inset1_draws_it(dataset_dir, ground_truth_path):
    """render() keeps its map inset and redraws only the strips where the map, a text line or a located
    sample changed: on 60 real frames (the clock, the metrics, a sample located on frame 20 and lost on
    frame 40, a mapping band a frame) its pixels are inset1's whole picture, and most frames are spliced.
    Given the map's changed rows (a rock sighting on frame 30, the evidence written on frame 45 among
    them), it compares only those and gives the same bytes."""
    config = Config()
    perceiver, world = Perceiver(config.perception, config.mapping), WorldMap(200, config.mapping)
    truth = load_ground_truth(ground_truth_path)
    renderer, fresh = InsetRenderer(truth, prerender_metrics=True), InsetRenderer(truth)
    hinted, narrow = InsetRenderer(truth, prerender_metrics=True), 0
    samples, spliced = ((100.2, 90.7), (190.5, 10.5), (3.0, 100.0)), 0  # the second far from any change
    for i, frame in enumerate(read_recording(dataset_dir).frames[100:160]):
        image = cv2.cvtColor(cv2.imread(str(frame.image_path)), cv2.COLOR_BGR2RGB)
        world.add(perceiver.perceive(image, Pose(frame.x, frame.y, frame.yaw, frame.pitch, frame.roll)))
        if i == 30:
            world.add_rock(20.5, 180.5)
        if i == 45:
            world.evidence[190, 10, 2] += 30.0
        map_image, navigable = world.image_with_navigable()
        detections = [(101.0, 91.0), (191.0, 11.0)] if 20 <= i < 40 else []
        got, _ = renderer.render(map_image, np.zeros((160, 320, 3), np.uint8), mission_time=0.04 * i,
                                 detections=detections, samples=samples, collected=i // 30, navigable=navigable)
        hint = world.changed_rows()
        narrow += hint[1] - hint[0] < 50
        assert hinted.render(map_image, np.zeros((160, 320, 3), np.uint8), mission_time=0.04 * i,
                             detections=detections, samples=samples, collected=i // 30, navigable=navigable,
                             changed_rows=hint)[0] == got, i
        located, mask = fresh._located_samples(tuple(detections), samples)
        want = fresh.inset1(map_image, mission_time=0.04 * i, metrics=fresh.metrics(map_image), located=located,
                            collected=i // 30, samples=samples, located_mask=mask)
        assert same_picture(got, encode_jpeg_b64(want)), i
        spliced += b"\xff\xdd" in base64.b64decode(got)[:700]
    assert spliced >= 50 and narrow >= 50


def test_strip_encoder_follows_any_change_and_size():
    """Pictures whose height and width are not multiples of 16, changed in one strip, in most strips,
    in none, and resized (the caller naming the changed strips): always encode_jpeg_b64's pixels; a
    picture mostly changed is encoded whole."""
    rng = np.random.default_rng(7)
    encoder = StripJpegEncoder()
    picture = rng.integers(0, 256, (75, 53, 3), np.uint8)
    sequence = [picture.copy()]
    picture[70, 3] = 0  # the last, partial strip
    sequence.append(picture.copy())
    picture[20:33] = 255  # two strips
    sequence += [picture.copy(), picture.copy()]  # and none
    picture[:] = rng.integers(0, 256, picture.shape, np.uint8)  # all
    sequence.append(picture.copy())
    picture[0, 0] = 1  # the first strip, right after a whole encoding
    sequence.append(picture.copy())
    sequence += [np.zeros((16, 40, 3), np.uint8), np.full((16, 40, 3), 9, np.uint8), picture]  # new sizes
    previous = None
    for i, rgb in enumerate(sequence):
        got = encoder.encode(rgb, strip_changes(previous, rgb))
        previous = rgb
        assert same_picture(got, encode_jpeg_b64(rgb)), i
        if i == 4:
            assert got == encode_jpeg_b64(rgb)  # all strips changed: the plain JPEG
    encoder.encode(picture, strip_changes(previous, picture))  # its strips kept
    before = picture.copy()
    picture[40:42] = 17  # changed in place after encoding: the strip the caller names is re-encoded
    assert same_picture(encoder.encode(picture, strip_changes(before, picture)), encode_jpeg_b64(picture))


def test_inset1_is_north_up_with_truth_and_text():
    world = np.zeros((200, 200, 3), np.uint8)
    world[5, 100, 2] = 255  # navigable cell near world y = 0 (south)
    truth = np.zeros((200, 200), np.uint8)
    truth[5, 150] = 255
    inset = inset_image1(world, truth, mission_time=12.34, located=1, collected=0)
    assert inset.dtype == np.uint8 and inset.shape == (200, 200, 3)
    assert inset[194, 100, 2] == 255  # flipped: world y 5 is near the bottom row
    assert inset[194, 150, 1] in (127, 128)  # ground truth at half strength in green
    plain = inset_image1(world, truth, mission_time=12.34, located=1, collected=0)
    assert np.array_equal(inset, plain)  # deterministic
    assert inset[:95, :80].max() == 255  # the text block at the top left


def test_located_samples_are_marked():
    world = np.zeros((200, 200, 3), np.uint8)
    inset = inset_image1(world, samples=[(150.0, 60.0), (180.0, 150.0)], located_mask=[True, False])
    assert inset[199 - 60, 150].tolist() == [255, 255, 255]
    assert inset[199 - 150, 180].tolist() == [0, 0, 0]


def test_create_output_images_are_jpeg_of_the_right_size():
    world = np.zeros((200, 200, 3), np.uint8)
    vision = np.zeros((160, 320, 3), np.uint8)
    vision[100:, :, 2] = 255
    one, two = create_output_images(world, vision, np.zeros((200, 200), np.uint8), mission_time=3.0,
                                    detections=[(10.0, 10.0)], samples=[(11.0, 11.0)], collected=1)
    assert decode(one).shape == (200, 200, 3)
    second = decode(two)
    assert second.shape == (160, 320, 3)
    assert second[130, 10, 0] > 200 and second[30, 10, 0] < 30  # BGR: blue navigable at the bottom


def test_inset2_converts_to_uint8():
    assert inset_image2(np.full((2, 2, 3), 300.0)).dtype == np.uint8
    assert inset_image2(np.full((2, 2, 3), 300.0)).max() == 255


def test_renderer_given_the_maps_navigable_channel_draws_the_same_insets():
    """Metrics from WorldMap.image_with_navigable's channel are the ones derived from the image itself."""
    rng = np.random.default_rng(3)
    world = WorldMap(200)
    world.evidence[..., 0] = rng.choice([0.0, 0.2, 1.0, 4.0], size=(200, 200))
    world.evidence[..., 2] = rng.choice([0.0, 0.2, 1.0, 4.0], size=(200, 200))
    truth = (rng.random((200, 200)) < 0.4).astype(np.uint8) * 255
    image, navigable = world.image_with_navigable()
    renderer = InsetRenderer(truth)
    derived = renderer.metrics(image)
    assert 0 < derived.mapped_pct < 100 and 0 < derived.fidelity_pct < 100
    assert renderer.metrics(image, navigable) == derived
    vision = np.zeros((160, 320, 3), np.uint8)
    assert pictures(renderer.render(image, vision, navigable=navigable)) == pictures(renderer.render(image, vision))


def test_prerendered_metric_lines_are_the_lines_putText_draws():
    """Every prerendered Mapped / Fidelity line equals a fresh rendering, and insets drawn with them are the same."""
    truth = np.zeros((200, 200), np.uint8)
    truth[50:150, 50:150] = 255
    prerendered, plain = InsetRenderer(truth, prerender_metrics=True), InsetRenderer(truth)
    assert len(prerendered._metric_lines) == 2002
    for (text, width), mask in prerendered._metric_lines.items():
        canvas = np.zeros((15, width, 3), np.uint8)
        cv2.putText(canvas, text, (0, 10), cv2.FONT_HERSHEY_COMPLEX, 0.4, (255, 255, 255), 1)
        assert width == 200 and 60 < mask.shape[1] < 100 and np.array_equal(canvas[:, :mask.shape[1]], mask), text
        assert not canvas[:, mask.shape[1]:].any(), text
    world = WorldMap(200)
    world.evidence[60:90, 60:120, 2] = 1.0
    world.evidence[100:110, 60:70, 0] = 1.0
    image = world.image()
    for mission_time in (0.0, 12.3, 456.7):
        assert np.array_equal(prerendered.inset1(image, mission_time=mission_time, metrics=prerendered.metrics(image)),
                              plain.inset1(image, mission_time=mission_time, metrics=plain.metrics(image)))


def test_a_renderer_reused_frame_after_frame_follows_the_detections():
    """The renderer keeps the located samples while the detections stay the same; its insets
    equal a fresh renderer's as detections come, stay and change."""
    image, vision = np.zeros((200, 200, 3), np.uint8), np.zeros((160, 320, 3), np.uint8)
    samples = ((20.0, 30.0), (120.5, 80.2))
    reused = InsetRenderer()
    for detections in ([], [(20.5, 31.0)], [(20.5, 31.0)], [(20.5, 31.0), (121.0, 80.0)], [(50.0, 50.0)]):
        assert pictures(reused.render(image, vision, detections=detections, samples=samples)) == \
            pictures(InsetRenderer().render(image, vision, detections=detections, samples=samples))
    inset = cv2.imdecode(np.frombuffer(base64.b64decode(reused.render(
        image, vision, detections=[(20.5, 31.0)], samples=samples)[0]), np.uint8), cv2.IMREAD_COLOR)
    assert inset[199 - 30, 20].min() > 200  # the located sample's white square, north-up
