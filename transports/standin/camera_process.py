"""The stand-in's camera modules (render, expose, FPGA pipeline): each camera runs in a process of
its own (`CameraProcess`) and the frame loop takes their frames in lock-step on the frame index.

Why processes and not threads: measured on this 2-core machine, two cameras stepping on two
threads took 2.4-2.7 ms a frame (3.2-3.6 ms of CPU), no faster than one after the other
(2 x 1.14 ms): most of a camera's step is short numpy calls that hold the interpreter lock, so
the threads serialise on it and pay for the hand-over. Camera modules are separate boards on
the real sensor too.

A camera process runs ahead of the frame loop by up to LEAD_FRAMES frames, on credit: the frame
loop grants LEAD_FRAMES at the start and one more for every frame it takes, so the cameras never
wait for each other or for the frame loop, and a camera descheduled for a few milliseconds on a
busy machine does not stall the frame (stepping each camera on request, one frame ahead, made
41 % of the frames late beside the monitor). The sensor is simulated, so running ahead changes
no frame. Over the pipe:

    to the camera     (credits: int, images_every: int, flow_stride: int), or None to stop
    from the camera   CameraFrame, frame after frame (or the exception that stopped it)

Only every `images_every`-th frame carries its image (57.6 KB) and its flow at the daemon's
stride, the frames the camera daemon may send, so the pipe carries a few MB/s instead of
180 MB/s of full flow fields.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np

LEAD_FRAMES = 8                    # how far a camera process may run ahead of the frame loop (23 ms)
STARTUP_TIMEOUT_S = 120.0          # the child imports numpy, numba and OpenCV and builds the panorama


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One camera's frame as the frame loop uses it (the in-process camera's too)."""

    frame_index: int
    dendrites: tuple
    axon: tuple
    sums: tuple                       # the gradient sums the FPGA sends (gradient.SUM_NAMES): ICD v2 CAN k = 7..9
    axis_deg: float
    rate_dps: float
    flags: int
    gain: float
    mean_pixel: float
    image: np.ndarray | None          # uint8 (240, 240), when asked for
    flow: np.ndarray | None           # float32 (2, H/s, W/s) at flow_stride s, when asked for
    flow_stride: int
    median_depth_m: float = float("inf")   # what the camera saw (sensor_core.world): the truth's v/D
    #: the frame's translation group the FPGA sends (group, its six sums): CAN k = 10, 11; None on the first
    translation: tuple | None = None
    #: the camera's v/D from the gradient estimator's joint fit (camera frame, rad/s; NaN: not known)
    v_over_d: tuple = (float("nan"),) * 3


def camera_frame(result, image, images: bool, flow_stride: int, median_depth_m: float) -> CameraFrame:
    """A CameraFrame of a pipeline StepResult and the exposed image."""
    flow = np.ascontiguousarray(result.flow[:, ::flow_stride, ::flow_stride]) if images else None
    return CameraFrame(result.frame_index, tuple(result.dendrites.tolist()), tuple(result.axon.tolist()),
                       tuple(result.sums.tolist()), result.axis_deg, result.rate_dps, result.flags, result.gain, result.mean_pixel,
                       image if images else None, flow, flow_stride, median_depth_m,
                       None if result.translation is None else (result.translation[0], tuple(result.translation[1].tolist())),
                       tuple(float(v) for v in result.gradient.translation))


def build_sensor(world: tuple, motion, seed: int, config, camera: int, options):
    """A camera's simulated sensor: world = (name, scene, seed) of sensor_core.world.make_world, its
    scene read from the stand-in's scene cache when it was built before (scene_cache)."""
    from sensor_core.simulator import SimulatedSensor
    from sensor_core.world import WORLD_SCENES, make_world

    from .scene_cache import scene as cached_scene
    name, scene, world_seed = world
    if isinstance(scene, str) and scene in WORLD_SCENES:
        scene = cached_scene(scene, world_seed)
    return SimulatedSensor(make_world(name, scene, world_seed), motion, seed, config, camera=camera, options=options)


def _serve(conn: Connection) -> None:
    """The child: builds the camera its first message names, then steps it while it has credit."""
    import cv2
    cv2.setNumThreads(1)
    try:
        world, motion, seed, config, camera, options = conn.recv()
    except (EOFError, OSError):
        return
    try:
        sensor = build_sensor(world, motion, seed, config, camera, options)
    except BaseException as exc:                    # told to the parent, which says it in a sentence
        _tell(conn, RuntimeError(f"camera {camera} could not start: {exc}"))
        return
    if not _tell(conn, "ready"):                    # the parent stopped while this camera was starting
        return
    credits, every, flow_stride = 0, 1, 1
    while True:
        try:
            while credits == 0 or conn.poll():      # wait for credit; take every message waiting
                message = conn.recv()
                if message is None:
                    return
                granted, every, flow_stride = message
                credits += granted
        except (EOFError, OSError, KeyboardInterrupt):   # the parent is gone or is stopping
            return
        try:
            images = sensor.frame_index % every == 0
            result, truth = sensor.step()
            reply = camera_frame(result, sensor.last_frame, images, flow_stride, truth.median_depth_m)
        except BaseException as exc:
            reply = RuntimeError(f"camera {camera} failed: {exc!r}")
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return
        if isinstance(reply, BaseException):
            return
        credits -= 1


class CameraProcess:
    """Camera `camera` of a rig (same world, seed, motion, configuration and camera options as camera
    0) in a child process that runs ahead on credit; `take()` gives its frames in order. world:
    (name, scene, seed) of sensor_core.world.make_world."""

    def __init__(self, world: tuple, motion, seed: int, config, camera: int, options=None):
        self.camera_index = camera
        # a fresh interpreter (not multiprocessing's spawn, which re-imports the caller's main
        # script, nor a fork of a process with threads), its end of a socket pair as fd 3
        ours, theirs = socket.socketpair()
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-c", f"from {__name__} import serve_fd; serve_fd({theirs.fileno()})"], pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL, process_group=0)     # Ctrl-C reaches its parent only, which stops it
        finally:
            theirs.close()
        self._conn = Connection(os.dup(ours.fileno()))
        ours.close()
        self._conn.send((world, motion, seed, config, camera, options))
        self._ready = False
        self._running = False               # credit granted

    def wait_ready(self, timeout: float = STARTUP_TIMEOUT_S) -> None:
        if self._ready:
            return
        try:
            started = self._conn.poll(timeout)
        except BaseException:                       # Ctrl-C while it starts: it goes with its parent, at once
            self._process.kill()
            self._process.wait()
            self._conn.close()
            raise
        if not started:
            self.stop()
            raise RuntimeError(f"camera {self.camera_index}'s process did not start within {timeout:.0f} s")
        reply = self._receive()
        if reply != "ready":
            self.stop()
            raise RuntimeError(f"camera {self.camera_index}'s process sent {reply!r} instead of ready")
        self._ready = True

    def take(self, images_every: int, flow_stride: int) -> CameraFrame:
        """The camera's next frame (waits for it); grants the credit for one more, which it will
        make with these settings (the first call grants LEAD_FRAMES)."""
        self.wait_ready()
        if not self._running:
            self._grant(LEAD_FRAMES, images_every, flow_stride)
            self._running = True
        reply = self._receive()
        if not isinstance(reply, CameraFrame):
            raise RuntimeError(f"camera {self.camera_index}'s process sent {reply!r}")
        self._grant(1, images_every, flow_stride)
        return reply

    def _grant(self, credits: int, images_every: int, flow_stride: int) -> None:
        try:
            self._conn.send((credits, images_every, flow_stride))
        except (BrokenPipeError, OSError):
            raise RuntimeError(self._ended()) from None

    def _receive(self):
        try:
            reply = self._conn.recv()
        except (EOFError, OSError):
            raise RuntimeError(self._ended()) from None
        if isinstance(reply, BaseException):
            raise reply
        return reply

    def _ended(self) -> str:
        try:
            code = self._process.wait(1.0)
        except subprocess.TimeoutExpired:
            code = None
        return f"camera {self.camera_index}'s process ended (exit code {code})"

    @property
    def pid(self) -> int:
        return self._process.pid

    def stop(self) -> None:
        """Ends the child (asks, then terminates it after 2 s); calling it again does nothing."""
        if self._conn.closed:
            return
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._conn.close()
        try:
            self._process.wait(2.0)
        except subprocess.TimeoutExpired:
            self._process.terminate()
            try:
                self._process.wait(2.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()


def _tell(conn: Connection, message) -> bool:
    """Sends to the parent; False (and nothing printed) when it has gone already."""
    try:
        conn.send(message)
        return True
    except (BrokenPipeError, ConnectionResetError, EOFError, OSError):
        return False


def end_with_parent() -> None:
    """Linux: this process is sent SIGKILL when the one that started it ends, however it ends (a
    parent killed while this one still starts, importing or compiling for seconds, would otherwise
    leave it running until it next looks at its connection). Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal
    pr_set_pdeathsig = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:                           # the parent was gone already
        os._exit(0)


def serve_fd(fd: int) -> None:
    """The child's entry point: serve the parent on the connection at file descriptor `fd`."""
    end_with_parent()
    _serve(Connection(fd))
