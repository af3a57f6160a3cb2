"""The stand-in's speed-ups change no output.

The renderer looks its rays up in panorama tile order (sensor_core/render.py, module docstring):
its images must equal, bit for bit, those of the plain pixel-order lookup it replaced, across
re-sorts, seams and poles, for a sibling too. The FPGA stage's CAN frames keep their payload as
bytes (transports/standin/runner.py `_can_message`): the ARM's node must receive the same frames."""

import cv2
import numpy as np
import pytest

import can
from sensor_core import geometry, render
from sensor_core.geometry import axis_vector, rotation_matrix
from sensor_core.render import FisheyeRenderer
from sensor_core.scenes import make_scene
from transports.standin.runner import _can_message


def _pixel_order_render(r: FisheyeRenderer, orientation: np.ndarray) -> np.ndarray:
    """The renderer's image as computed before the tile order: rays in pixel order, remap, scatter."""
    index = np.flatnonzero(geometry.circle_mask().ravel())
    n_rows, n_cols = r._map_x.shape
    rays = np.zeros((3, n_rows * n_cols), np.float32)
    rays[0] = 1.0
    rays[:, :index.size] = geometry.pixel_rays().reshape(-1, 3)[index].T
    m = np.matmul(r._frame, orientation).astype(np.float32)
    map_x, map_y = np.empty((n_rows, n_cols), np.float32), np.empty((n_rows, n_cols), np.float32)
    render._panorama_maps(m, rays, r._col_scale, r._col_offset, r._row_scale, r._row_offset,
                          map_x.reshape(-1), map_y.reshape(-1))
    values = cv2.remap(r._pano, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    image = np.zeros(geometry.IMAGE_SIZE * geometry.IMAGE_SIZE, np.float32)
    image[index] = values.reshape(-1)[:index.size]
    return image.reshape(geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)


def _orientations(n: int, seed: int):
    """A turning camera (the stand-in's motion, fast) that jumps to a random orientation now and then."""
    rng = np.random.default_rng(seed)
    orientation = np.eye(3)
    step = rotation_matrix(axis_vector(20.0), np.radians(2.5))
    for i in range(n):
        if i % 40 == 0:
            q = rng.normal(size=3)
            orientation = rotation_matrix(q / np.linalg.norm(q), rng.uniform(0.0, 2 * np.pi))
        orientation = orientation @ step
        yield orientation


@pytest.fixture(scope="module")
def scene():
    return make_scene("A", 0)


@pytest.mark.slow
def test_tile_order_renders_the_pixel_order_images_bit_for_bit(scene):
    renderer = FisheyeRenderer(scene)
    sibling = renderer.sibling()
    frames = 4 * render.REORDER_FRAMES + 40
    for i, orientation in enumerate(_orientations(frames, seed=3)):
        expected = _pixel_order_render(renderer, orientation)
        assert np.array_equal(renderer.render(orientation), expected), f"frame {i}"
        if i % 3 == 0:                                  # a sibling re-sorts on its own schedule
            assert np.array_equal(sibling.render(orientation.T), _pixel_order_render(sibling, orientation.T))
    assert renderer._renders == frames


def test_tile_order_is_a_permutation_that_keeps_the_tail(scene):
    renderer = FisheyeRenderer(scene)
    before = renderer._index.copy()
    renderer.render(rotation_matrix(axis_vector(45.0), 1.0))
    after = renderer._index
    assert not np.array_equal(after, before)
    assert np.array_equal(np.sort(after), before)
    tail = render.FIXED_TAIL
    assert np.array_equal(after[-tail:], before[-tail:])


def test_frames_with_bytes_payloads_arrive_as_the_usual_frames():
    channel = f"vs-test-equivalence-{id(object())}"
    fpga, arm = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        payloads = [(0x120 + k, bytes(range(k, k + 8))) for k in range(10)]
        for arbitration_id, data in payloads:
            message = _can_message(arbitration_id, data)
            assert message.equals(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False),
                                  timestamp_delta=None)
            fpga.send(message)
        for arbitration_id, data in payloads:
            received = arm.recv(0)
            assert received.arbitration_id == arbitration_id and not received.is_extended_id
            assert isinstance(received.data, bytearray) and received.data == data and received.dlc == 8
        assert arm.recv(0) is None
    finally:
        fpga.shutdown()
        arm.shutdown()
