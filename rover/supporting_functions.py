"""Mission metrics and the two inset images the simulator shows beside the camera.

The metrics follow the Udacity starter's ``create_output_images``:

* a map cell is *navigable* when its navigable evidence is positive and at least its
  obstacle evidence (both channels count frames' worth of observation, so they compare
  directly; :meth:`rover.perception.WorldMap.image` draws only the winning class);
* **mapped %** = navigable cells that are ground-truth navigable / all ground-truth navigable cells;
* **fidelity %** = navigable cells that are ground-truth navigable / all navigable cells (0 when none);
* **rocks located** = known sample positions with a rock detection closer than 3 m;
* **rocks collected** = initial sample count minus the telemetry's ``sample_count``.

Images are uint8 RGB throughout (OpenCV 5's putText refuses float images).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import pybase64
import simplejpeg

from rover.config import ConfigError

LOCATED_RADIUS = 3.0  # [m] a detection this close to a sample locates it (strictly closer, as the starter)
_FONT = cv2.FONT_HERSHEY_COMPLEX
_LINE_HEIGHT, _LINE_BASELINE = 15, 10  # [px] text line pitch and baseline within a line, as the starter


@dataclass(frozen=True)
class MapMetrics:
    mapped_pct: float  # share of ground-truth navigable cells the map calls navigable
    fidelity_pct: float  # share of the map's navigable cells that are truly navigable


def load_ground_truth(path: str | Path, size: int = 200, option: str = "") -> np.ndarray:
    """A ground-truth map (map_bw.png: any image, a cell navigable where its grey level is not 0) as a
    (size, size) uint8 0/255 mask, row = world y; ConfigError naming ``option`` (the CLI's) and the file.

    Read as bytes, so paths OpenCV's own reader mishandles (non-ASCII on Windows) load too.
    """
    where = f"{option}: {path}" if option else str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read the ground truth: {exc.strerror or exc}") from None
    image = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ConfigError(f"{where}: the ground truth is not a readable image")
    if image.shape != (size, size):
        raise ConfigError(f"{where}: the ground truth is {image.shape[1]}x{image.shape[0]}, expected {size}x{size}")
    return np.where(image > 0, 255, 0).astype(np.uint8)


def load_spawn_points(path: str | Path) -> np.ndarray:
    """The sample spawn points (sample_spawn_points_xz.csv: a header, then 'index,x,z' rows) as an
    (n, 2) float array of world (x, y) [m]; ConfigError naming the file and line otherwise."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the spawn points: {exc}") from None
    points = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        try:
            x, y = float(fields[1]), float(fields[2])
        except (IndexError, ValueError):
            raise ConfigError(f"{path}: line {number} is not 'index,x,z': {line[:60]!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ConfigError(f"{path}: line {number} has a non-finite coordinate")
        points.append((x, y))
    if not points:
        raise ConfigError(f"{path}: no spawn points (expected a header line, then 'index,x,z' rows)")
    return np.array(points, float)


def truth_mask(ground_truth: np.ndarray) -> np.ndarray:
    """Boolean (row = y, col = x) ground truth from map_bw.png as loaded (2-D, or 3-D: any channel set)."""
    return ground_truth > 0 if ground_truth.ndim == 2 else ground_truth.max(axis=2) > 0


def navigable_cells(worldmap_image: np.ndarray) -> np.ndarray:
    """Boolean map of the cells counted as navigable: navigable evidence present and >= obstacle's."""
    return _navigable_u8(worldmap_image) > 0


def _navigable_u8(worldmap_image: np.ndarray) -> np.ndarray:
    """:func:`navigable_cells` as a 0/255 uint8 mask (OpenCV's channel ops are several times faster).

    On uint8, navigable >= obstacle and navigable > 0 is navigable >= max(obstacle, 1).
    """
    nav = cv2.extractChannel(worldmap_image, 2)
    return cv2.compare(nav, cv2.max(cv2.extractChannel(worldmap_image, 0), 1), cv2.CMP_GE)


def map_metrics(worldmap_image: np.ndarray, ground_truth: np.ndarray) -> MapMetrics:
    """Mapped and fidelity percentages of a (row = y, col = x) map against a ground-truth mask."""
    found = navigable_cells(worldmap_image)
    truth = truth_mask(ground_truth)
    good = np.count_nonzero(found & truth)
    total = np.count_nonzero(found)
    return MapMetrics(
        mapped_pct=100.0 * good / max(np.count_nonzero(truth), 1),
        fidelity_pct=100.0 * good / total if total else 0.0,
    )


def located_samples(detections: Iterable[tuple[float, float]], samples: Sequence[tuple[float, float]],
                    radius: float = LOCATED_RADIUS) -> np.ndarray:
    """Per sample position (x, y) [m]: is a rock detection (x, y) [m] closer than ``radius``? (bool array)

    Plain Python: a handful of samples and detections, every frame, where numpy's per-call cost dominates.
    """
    points = [(float(x), float(y)) for x, y in detections]
    return np.array([any(math.hypot(sx - x, sy - y) < radius for x, y in points) for sx, sy in samples], bool)


def rocks_located(detections: Iterable[tuple[float, float]], samples: Sequence[tuple[float, float]],
                  radius: float = LOCATED_RADIUS) -> int:
    """Number of sample positions with a rock detection closer than ``radius`` [m]."""
    return int(np.count_nonzero(located_samples(detections, samples, radius)))


def encode_jpeg_b64(rgb: np.ndarray, quality: int = 75) -> str:
    """Base64 JPEG (4:2:0) of an RGB uint8 image, as the simulator's inset fields expect.

    simplejpeg takes RGB as it is, so there is no channel swap before libjpeg-turbo.
    """
    jpeg = simplejpeg.encode_jpeg(np.ascontiguousarray(rgb), quality, colorspace="RGB", colorsubsampling="420")
    return pybase64.b64encode_as_string(jpeg)


_SOF0, _SOS, _RST0, _DRI = 0xC0, 0xDA, 0xD0, b"\xff\xdd"  # JPEG markers (the byte after 0xFF; DRI whole)
_MCU_ROWS = 16  # [px] an MCU row at 4:2:0


class _ScanMarkers(dict):
    """strips -> the markers after each strip's data in one scan: restarts RST0..RST7 in turn, then the
    end of the image."""

    def __missing__(self, strips: int) -> tuple[bytes, ...]:
        markers = self[strips] = (*(bytes((0xFF, _RST0 + k % 8)) for k in range(strips - 1)), b"\xff\xd9")
        return markers


_SCAN_MARKERS = _ScanMarkers()


def _jpeg_layout(jpeg: bytes) -> tuple[int, int, int]:
    """(offset of the SOF0 segment, of the SOS segment, of the SOS segment's end) of a baseline JPEG as
    simplejpeg writes it: marker segments, then one scan; ValueError when it is not laid out so."""
    at, sof = 2, None
    while at + 4 <= len(jpeg) and jpeg[at] == 0xFF:
        marker, length = jpeg[at + 1], int.from_bytes(jpeg[at + 2:at + 4], "big")
        if marker == _SOF0:
            sof = at
        elif marker == _SOS and sof is not None:
            return sof, at, at + 2 + length
        at += 2 + length
    raise ValueError("not a single-scan baseline JPEG")


class StripJpegEncoder:
    """:func:`encode_jpeg_b64` for a picture redrawn frame after frame where a few parts change (the map
    inset: the clock line, the metric lines, the band the frame voted in), re-encoding only the 16-row
    strips (MCU rows at 4:2:0) that changed since the last picture.

    The picture is written with a restart marker after every MCU row, so each row's entropy-coded data
    stands on its own: colour conversion, subsampling and DCT work within an MCU row, the DC prediction
    restarts at each marker and the Huffman tables are the standard ones, so a strip encoded as a
    picture of its own carries the very bytes the whole picture would. The decoded pixels are those of
    :func:`encode_jpeg_b64`'s picture, to the bit (tests/test_metrics.py checks this). When most strips
    changed, the picture is encoded whole, as encode_jpeg_b64 does (and its strips one by one the next time).
    """

    def __init__(self, quality: int = 75, *, whole_share: float = 0.6):
        self.quality = quality
        self.whole_share = whole_share  # more than this share of the strips changed: encode the picture whole
        self._shape: tuple[int, ...] | None = None  # the last picture's shape
        self._segments: list[bytes | None] = []  # per strip of it: its entropy-coded data; None: not kept
        self._strip_headers: dict[int, bytes] = {}  # strip height -> the headers simplejpeg writes for it
        self._header = b""  # the whole picture's: a strip's headers with its height and a restart interval
        self._tables = b""  # the strips' headers less their height

    def encode(self, rgb: np.ndarray, changed: list[bool]) -> str:
        """Base64 JPEG of ``rgb`` (uint8 (height, width, 3)), the picture ``encode_jpeg_b64(rgb, quality)`` gives.

        ``changed``, per strip: whether it changed since the picture this encoder encoded last (the caller
        knows, as InsetRenderer does, and is trusted). A picture of another shape is encoded whole.
        """
        rgb = np.ascontiguousarray(rgb)
        if self._shape != rgb.shape or rgb.dtype != np.uint8 or sum(changed) > self.whole_share * len(changed):
            return self._encode_whole(rgb)
        for k, (new, kept) in enumerate(zip(changed, self._segments)):
            if not (new or kept is None):
                continue
            rows = rgb[k * _MCU_ROWS:(k + 1) * _MCU_ROWS]
            strip = simplejpeg.encode_jpeg(rows, self.quality, colorspace="RGB", colorsubsampling="420")
            header = self._strip_header(len(rows), strip)
            if header is None or not strip.startswith(header):  # not the layout the splice relies on
                return self._encode_whole(rgb)
            self._segments[k] = strip[len(header):-2]  # between the headers and the end-of-image marker
        markers = _SCAN_MARKERS[len(self._segments)]
        return pybase64.b64encode_as_string(self._header + b"".join(itertools.chain.from_iterable(
            zip(self._segments, markers))))

    def _encode_whole(self, rgb: np.ndarray) -> str:
        """The picture as encode_jpeg_b64 writes it; its strips are encoded one by one from the next
        picture on."""
        jpeg = simplejpeg.encode_jpeg(rgb, self.quality, colorspace="RGB", colorsubsampling="420")
        if self._shape != rgb.shape:
            self._strip_headers.clear()
            self._header = b""
            self._shape = rgb.shape
        self._segments = [None] * -(-rgb.shape[0] // _MCU_ROWS)
        return pybase64.b64encode_as_string(jpeg)

    def _strip_header(self, rows: int, strip: bytes) -> bytes | None:
        """The headers of a ``rows``-high strip's JPEG (None if it is not laid out as expected); the
        whole picture's headers are built from the first strip's."""
        header = self._strip_headers.get(rows)
        if header is None:
            try:
                sof, sos, end = _jpeg_layout(strip)
            except ValueError:
                return None
            header = strip[:end]
            tables = header[:sof + 5] + header[sof + 7:]  # all but the height: the same for every strip
            if not self._header:
                height, width = self._shape[:2]
                restart = _DRI + (4).to_bytes(2, "big") + (-(-width // _MCU_ROWS)).to_bytes(2, "big")
                self._header = header[:sof + 5] + height.to_bytes(2, "big") + header[sof + 7:sos] + restart + \
                    header[sos:]
                self._tables = tables
            elif tables != self._tables:
                return None
            self._strip_headers[rows] = header
        return header


def map_overlay(worldmap_image: np.ndarray, ground_truth: np.ndarray | None = None,
                truth_weight: float = 0.5) -> np.ndarray:
    """The world map north-up (uint8 RGB, row 0 = north), the ground truth added in green at ``truth_weight``."""
    plot = worldmap_image
    if ground_truth is not None:
        plot = cv2.add(plot, _truth_layer(truth_mask(ground_truth), truth_weight))
    return np.ascontiguousarray(plot[::-1])


def _truth_layer(truth: np.ndarray, weight: float) -> np.ndarray:
    """The green layer cv2.addWeighted(map, 1, truth * 255, weight, 0) adds, precomputed as uint8."""
    layer = np.zeros((*truth.shape, 3), np.uint8)
    layer[..., 1] = truth * np.uint8(round(255 * weight))
    return layer


class InsetRenderer:
    """Draws and encodes the two insets, holding what stays the same from frame to frame.

    The ground truth's green layer and cell count are computed once; each distinct text line is
    rendered once and then stamped, since putText is the slowest step of drawing a frame's inset.
    With ``prerender_metrics`` every possible Mapped and Fidelity line (0.0 to 100.0%, 2002 of
    them, 30 ms, 7 MB) is rendered up front: during a mission they change every frame or two, and
    a putText on the frame's cold caches costs some 40 us.
    """

    _MAX_CACHED_LINES = 512

    def __init__(self, ground_truth: np.ndarray | None = None, truth_weight: float = 0.5, *,
                 prerender_metrics: bool = False):
        self.truth = None if ground_truth is None else truth_mask(ground_truth)
        self._truth_cells = 0 if self.truth is None else int(np.count_nonzero(self.truth))
        # the ground truth's green layer, north up as the inset
        self._layer_north = None if self.truth is None else cv2.flip(_truth_layer(self.truth, truth_weight), 0)
        self._truth_u8 = None if self.truth is None else self.truth.astype(np.uint8) * np.uint8(255)
        self._lines: dict[tuple[str, int], np.ndarray] = {}  # (text, inset width) -> _line_raster
        self._metric_lines: dict[tuple[str, int], np.ndarray] = {}
        self._line_rows: dict[tuple[str, int], tuple[int, int]] = {}  # (text, inset width) -> _drawn_rows
        self._located: tuple[tuple, int, np.ndarray] | None = None  # ((detections, samples), count, mask)
        self._map_encoder = StripJpegEncoder()  # the map inset changes in a few strips a frame; the vision one all over
        # render's last map inset: (the map it was drawn from, its text lines, its squares, the picture)
        self._drawn: tuple[np.ndarray, list[str], list[tuple[int, int]], np.ndarray] | None = None
        if prerender_metrics and self.truth is not None:
            width = self.truth.shape[1]
            for label, tenths in itertools.product(("Mapped", "Fidelity"), range(1001)):
                text = _metric_line(label, tenths / 10)
                self._metric_lines[text, width] = _line_raster(text, width)

    def metrics(self, worldmap_image: np.ndarray, navigable: np.ndarray | None = None) -> MapMetrics | None:
        """Mapped and fidelity of ``worldmap_image`` (as :func:`map_metrics`); None without ground truth.

        ``navigable``, if given, is uint8 and nonzero exactly on the image's navigable cells, as
        :meth:`rover.perception.WorldMap.image_with_navigable` returns it.
        """
        if self.truth is None:
            return None
        found = _navigable_u8(worldmap_image) if navigable is None else navigable
        good = cv2.countNonZero(cv2.bitwise_and(found, self._truth_u8))
        total = cv2.countNonZero(found)
        return MapMetrics(mapped_pct=100.0 * good / max(self._truth_cells, 1),
                          fidelity_pct=100.0 * good / total if total else 0.0)

    def inset1(self, worldmap_image: np.ndarray, *, mission_time: float = 0.0, metrics: MapMetrics | None = None,
               located: int = 0, collected: int = 0, samples: Sequence[tuple[float, float]] = (),
               located_mask: Sequence[bool] = ()) -> np.ndarray:
        """The world map north-up (uint8 RGB, (size, size, 3)), the ground truth blended in green,
        located samples as white squares, and Time / Mapped / Fidelity / Rocks written on it."""
        plot = np.empty(worldmap_image.shape, np.uint8)
        self._draw_rows(plot, worldmap_image, 0, len(plot), _text_lines(mission_time, metrics, located, collected),
                        _squares(samples, located_mask))
        return plot

    def _draw_rows(self, plot: np.ndarray, worldmap_image: np.ndarray, top: int, bottom: int, lines: list[str],
                   squares: list[tuple[int, int]]) -> None:
        """Draw rows top..bottom of the inset into ``plot``: the map's rows north up with the truth layer,
        then the parts of the located samples' squares (their cells, :func:`_squares`) and of the text lines there."""
        size = len(plot)
        rows = plot[top:bottom]
        cv2.flip(worldmap_image[size - bottom:size - top], 0, dst=rows)
        if self._layer_north is not None:
            cv2.add(rows, self._layer_north[top:bottom], dst=rows)
        for col, y in squares:
            row = size - 1 - y  # north up
            span = range(size)[max(row - 2, 0):row + 2]  # the rows of the whole picture's square
            low, high = max(span.start, top), min(span.stop, bottom)
            if low < high:
                plot[low:high, max(col - 2, 0):col + 2] = 255
        for i, text in enumerate(lines):
            low, high = max(_LINE_HEIGHT * i, top), min(_LINE_HEIGHT * (i + 1), bottom)
            if low < high:
                mask = self._line_mask(text, plot.shape[1])
                strip = plot[low:high, :mask.shape[1]]
                np.bitwise_or(strip, mask[low - _LINE_HEIGHT * i:high - _LINE_HEIGHT * i], out=strip)

    def _map_inset(self, worldmap_image: np.ndarray, lines: list[str], squares: list[tuple[int, int]],
                   changed_rows: tuple[int, int] | None = None) -> str:
        """The map inset as base64 JPEG, redrawn and re-encoded only in the strips where the map, a text
        line or a square changed since the last one (the inset :meth:`inset1` draws, to the bit); the map
        is compared within ``changed_rows`` only when they are given (see :meth:`render`)."""
        drawn = self._drawn
        if (drawn is None or drawn[0].shape != worldmap_image.shape or worldmap_image.dtype != np.uint8
                or drawn[2] != squares):
            plot = np.empty(worldmap_image.shape, np.uint8)
            self._draw_rows(plot, worldmap_image, 0, len(plot), lines, squares)
            self._drawn = (worldmap_image.copy(), lines, squares, plot)
            return self._map_encoder.encode(plot, changed=[True] * -(-len(plot) // _MCU_ROWS))
        last_map, last_lines, _, plot = drawn
        size = len(plot)
        # Where the map changed, per strip of the inset (the map rows each one shows: _strip_starts).
        word, starts = _strip_starts(size, worldmap_image[0].nbytes)
        if changed_rows is None:
            changed = np.logical_or.reduceat(np.not_equal(worldmap_image.reshape(-1).view(word),
                                                          last_map.reshape(-1).view(word)), starts)[::-1].tolist()
        else:  # the same, from the given rows' comparison
            changed = [False] * len(starts)
            low, high = max(changed_rows[0], 0), min(changed_rows[1], size)
            if low < high:
                rows = np.not_equal(worldmap_image[low:high].reshape(high - low, -1).view(word),
                                    last_map[low:high].reshape(high - low, -1).view(word)).any(axis=1)
                for row in (np.flatnonzero(rows) + low).tolist():
                    changed[(size - 1 - row) // _MCU_ROWS] = True
        for i, (text, last) in enumerate(itertools.zip_longest(lines, last_lines)):
            if text != last:  # the strips under either line's drawn rows
                for line in (text, last):
                    if line is not None:
                        low, high = self._drawn_rows(line, plot.shape[1])
                        for k in range((_LINE_HEIGHT * i + low) // _MCU_ROWS,
                                       min(-(-(_LINE_HEIGHT * i + high) // _MCU_ROWS), len(changed))):
                            changed[k] = True
        for strip_changed, run in itertools.groupby(range(len(changed)), changed.__getitem__):
            if strip_changed:  # a run of changed strips, drawn at once
                first = next(run)
                top, bottom = first * _MCU_ROWS, min((first + 1 + sum(1 for _ in run)) * _MCU_ROWS, size)
                self._draw_rows(plot, worldmap_image, top, bottom, lines, squares)
                np.copyto(last_map[size - bottom:size - top], worldmap_image[size - bottom:size - top])
        self._drawn = (last_map, lines, squares, plot)
        return self._map_encoder.encode(plot, changed=changed)

    def _located_samples(self, detections: tuple, samples: tuple) -> tuple[int, np.ndarray]:
        """(count, :func:`located_samples`), kept while the detections and samples stay the same
        (they change a few times a mission, and are asked for every frame)."""
        if self._located is None or self._located[0] != (detections, samples):
            mask = located_samples(detections, samples)
            self._located = ((detections, samples), int(np.count_nonzero(mask)), mask)
        return self._located[1], self._located[2]

    def _drawn_rows(self, text: str, width: int) -> tuple[int, int]:
        """The rows low..high of a text line's raster that it draws on (kept per line)."""
        key = (text, width)
        rows = self._line_rows.get(key)
        if rows is None:
            if len(self._line_rows) >= 4 * self._MAX_CACHED_LINES:
                self._line_rows.clear()
            drawn = np.flatnonzero(self._line_mask(text, width).any(axis=(1, 2)))
            rows = self._line_rows[key] = (int(drawn[0]), int(drawn[-1]) + 1) if drawn.size else (0, 0)
        return rows

    def _line_mask(self, text: str, width: int) -> np.ndarray:
        key = (text, width)
        mask = self._metric_lines.get(key)
        if mask is None:
            mask = self._lines.get(key)
        if mask is None:
            if len(self._lines) >= self._MAX_CACHED_LINES:
                self._lines.clear()
            mask = self._lines[key] = _line_raster(text, width)
        return mask

    def render(self, worldmap_image: np.ndarray, vision_image: np.ndarray, *, mission_time: float = 0.0,
               detections: Iterable[tuple[float, float]] = (), samples: Sequence[tuple[float, float]] = (),
               collected: int = 0, navigable: np.ndarray | None = None,
               changed_rows: tuple[int, int] | None = None) -> tuple[str, str]:
        """The two insets as base64 JPEG: the annotated world map and the vision image.

        ``detections`` are located rock positions, ``samples`` the known sample positions (x, y) [m];
        fidelity and mapped are shown only with a ground truth; ``navigable`` as for :meth:`metrics`.
        ``changed_rows``, if given, are the rows low..high of the map outside which it is the same as at
        the last render (:meth:`rover.perception.WorldMap.changed_rows`; trusted): only they are compared.
        """
        located, located_mask = self._located_samples(tuple(detections), tuple(samples))
        lines = _text_lines(mission_time, self.metrics(worldmap_image, navigable), located, collected)
        return (self._map_inset(worldmap_image, lines, _squares(samples, located_mask), changed_rows),
                encode_jpeg_b64(inset_image2(vision_image)))


@functools.lru_cache(maxsize=8)
def _strip_starts(size: int, row_bytes: int) -> tuple[type, np.ndarray]:
    """(the word a map image of ``size`` rows of ``row_bytes`` is compared in: 8 bytes when its rows are
    made of them, the first word of the map rows each strip of the inset shows): strip k shows the
    map's rows from size - 16·(k + 1) to size - 16·k (north up), listed last strip first."""
    word = np.uint64 if row_bytes % 8 == 0 else np.uint8
    row_words = row_bytes // np.dtype(word).itemsize
    starts = np.maximum(size - _MCU_ROWS * np.arange(-(-size // _MCU_ROWS), 0, -1), 0) * row_words
    starts.flags.writeable = False  # shared by every call
    return word, starts


def _text_lines(mission_time: float, metrics: MapMetrics | None, located: int, collected: int) -> list[str]:
    """The map inset's text, a line each: Time, Mapped and Fidelity (with metrics), Rocks."""
    lines = [f"Time: {mission_time:.1f} s"]
    if metrics is not None:
        lines += [_metric_line("Mapped", metrics.mapped_pct), _metric_line("Fidelity", metrics.fidelity_pct)]
    return lines + ["Rocks", f"  Located: {located}", f"  Collected: {collected}"]


def _squares(samples: Sequence[tuple[float, float]], located_mask: Sequence[bool]) -> list[tuple[int, int]]:
    """The located samples' cells (column, world row): where the map inset draws their squares."""
    return [(int(x), int(y)) for (x, y), found in zip(samples, located_mask) if found]


def _metric_line(label: str, percent: float) -> str:
    return f"{label}: {percent:.1f}%"


def _line_raster(text: str, width: int) -> np.ndarray:
    """One inset text line as drawn in white on black, its columns cut after the last one drawn on."""
    canvas = np.zeros((_LINE_HEIGHT, width, 3), np.uint8)
    cv2.putText(canvas, text, (0, _LINE_BASELINE), _FONT, 0.4, (255, 255, 255), 1)
    x, _, w, _ = cv2.boundingRect(cv2.extractChannel(canvas, 0))
    return canvas[:, :x + w].copy()


def inset_image1(worldmap_image: np.ndarray, ground_truth: np.ndarray | None = None, **kwargs) -> np.ndarray:
    """:meth:`InsetRenderer.inset1` for a one-off picture (keywords as there)."""
    return InsetRenderer(ground_truth).inset1(worldmap_image, **kwargs)


def inset_image2(vision_image: np.ndarray) -> np.ndarray:
    """The vision image (obstacle, rock, navigable in red, green, blue) as uint8 RGB."""
    return vision_image if vision_image.dtype == np.uint8 else np.clip(vision_image, 0, 255).astype(np.uint8)


def create_output_images(worldmap_image: np.ndarray, vision_image: np.ndarray,
                         ground_truth: np.ndarray | None = None, **kwargs) -> tuple[str, str]:
    """The two insets as base64 JPEG for a one-off call; see :meth:`InsetRenderer.render` (keywords as there).

    A controller keeps one :class:`InsetRenderer` instead, which reuses the ground truth and text.
    """
    return InsetRenderer(ground_truth).render(worldmap_image, vision_image, **kwargs)
