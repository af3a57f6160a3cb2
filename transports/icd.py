"""The interface control document (docs/icd.md) as constants: every wire number exactly once.

Codecs, links, stand-ins and tests import these names; nobody retypes a number of the ICD. Struct
layouts are precompiled `struct.Struct` objects built from the counts below, and their sizes are
checked against the sizes the ICD states when this module is imported.
"""

from __future__ import annotations

import struct

# The cell layout and the CELLS flag bits are produced by the pipeline; sensor_core owns them.
from sensor_core.config import FPS as SENSOR_FPS
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_GAIN_AT_LIMIT, FLAG_RATE_SATURATED, FLAG_RATE_VALID  # noqa: F401
from sensor_core.estimator import FLAG_TRANSLATION  # noqa: F401  (bit 4: the reading withheld for translation)
from sensor_core.fixedpoint import ONE as CELL_SCALE  # noqa: F401  (cell value = raw / 128, serial and CAN)
from sensor_core.geometry import N_HS, N_VS
from sensor_core.gradient import N_SUMS, N_SUMS_WITHOUT_NOISE, SUM_COUNTS, SUM_NAMES  # noqa: F401  (the gradient sums: CAN k = 7..9, serial extras)
from sensor_core.gradient import GROUP_SIZE, TRANSLATION_GROUPS  # noqa: F401  (the translation sums: CAN k = 10, 11)

# --- shared -----------------------------------------------------------------------------------
# every multi-byte field on every link is little-endian (the codecs' struct formats say '<')
SEQ_MODULUS = 2**32                 # seq, t_us (serial) and frame_id are u32 counters that wrap
N_CAMERAS = 2                       # camera index 0 or 1
N_DENDRITES = N_VS + N_HS           # dendritic vector order: VS1..VS10, HSN, HSE, HSS
N_AXON = N_VS                       # VS1..VS10 axon terminals

# --- 4.1 serial: ARM -> host ------------------------------------------------------------------
SERIAL_BAUD = 921_600               # 8N1 default
SERIAL_BITS_PER_BYTE = 10           # 8N1: start bit, 8 data bits, stop bit
SERIAL_BYTES_S = SERIAL_BAUD // SERIAL_BITS_PER_BYTE     # 92,160 bytes/s: what the line carries at most
SERIAL_BUDGET_FRACTION = 0.8        # the whole v2 stream (two cameras, 350 Hz) within 80 % of it
SERIAL_BUDGET_BYTES_S = SERIAL_BUDGET_FRACTION * SERIAL_BAUD / SERIAL_BITS_PER_BYTE   # 73,728 bytes/s
SERIAL_DELIMITER = b"\x00"          # packet = COBS(body) + 0x00
SERIAL_CRC_INIT = 0xFFFF            # CRC-16/CCITT-FALSE: binascii.crc_hqx(data, SERIAL_CRC_INIT)
SERIAL_COBS_BLOCK = 0xFE            # COBS: a code byte per zero, plus one per 254 non-zero bytes in a row

SERIAL_TYPE_CELLS = 0x01
SERIAL_TYPE_STATUS = 0x02
SERIAL_TYPE_ESTIMATE = 0x03         # ICD v2

SERIAL_HEADER = struct.Struct("<BB")        # type u8 | version u8
SERIAL_CRC = struct.Struct("<H")            # crc u16 after the payload
SERIAL_STATUS_PERIOD_S = 1.0        # STATUS: one a second (v2: one a second per camera)

# flags: bit0 axis valid, bit1 rate valid, bit2 rate saturated, bit3 gain at limit (imported above)

AXIS_SCALE_DEG = 0.01               # axis_cdeg: value = raw * 0.01 deg
RATE_SCALE_DPS = 0.1                # rate_ddps: value = raw * 0.1 deg/s
GAIN_SCALE = 256                    # status gain: value = raw / 256

# version 1 (these names keep meaning version 1, forever)
SERIAL_VERSION_CELLS = 1
SERIAL_VERSION_STATUS = 1
SERIAL_CELLS_PAYLOAD_SIZE = 106
SERIAL_CELLS_PAYLOAD = struct.Struct(f"<IIBB{N_DENDRITES}i{N_AXON}ihh")
# seq u32, t_us u32, gain u16 (/256), exposure_us u16, mean_pixel u8, can_errors u16, uptime_s u32
SERIAL_STATUS_PAYLOAD = struct.Struct("<IIHHBHI")
SERIAL_STATUS_PAYLOAD_SIZE = SERIAL_STATUS_PAYLOAD.size   # 19: the ICD gives the fields, not the sum

# version 2 (docs/icd.md, "Version 2")
SERIAL_VERSION_CELLS_V2 = 2
SERIAL_VERSION_STATUS_V2 = 2
SERIAL_VERSION_ESTIMATE = 2         # ESTIMATE's first version is 2: ICD v2 introduces the type
# CELLS v2: seq u32, t_us u32, camera u8, flags u8, n_dendrites u8, n_axon u8, n_extra u8,
# exp_dendrites i8, exp_axon i8, exp_extra i8, then n_dendrites x i16, n_axon x i16 (mantissas),
# axis_cdeg i16, rate_ddps i16, then n_extra x i16 (mantissas of the extra sums)
SERIAL_CELLS_V2_HEAD = struct.Struct("<IIBBBBBbbb")
SERIAL_CELLS_V2_HEAD_SIZE = 16
SERIAL_CELLS_V2_PAYLOAD = struct.Struct(f"<IIBBBBBbbb{N_DENDRITES}h{N_AXON}hhh")   # up to rate_ddps
SERIAL_CELLS_V2_PAYLOAD_SIZE = 66   # with n_extra = 0; every extra sum adds SERIAL_EXTRA_SIZE
SERIAL_CELLS_V2_N_EXTRA_OFFSET = 12  # payload offset of n_extra
SERIAL_EXTRA_SIZE = 2               # one extra sum: an i16 mantissa
SERIAL_N_EXTRA = N_SUMS             # extra values a CELLS v2 record carries: the gradient sums (0 without them)
SERIAL_MAX_EXTRA = 11               # the most a receiver accepts: what the 80 % budget leaves with two cameras
# block floating point: value = mantissa * 2**exponent, one exponent per group
BFP_MANTISSA_MAX = 2**15 - 1        # mantissas in [-32767, 32767]; -32768 is never sent
BFP_EXP_MIN, BFP_EXP_MAX = -128, 127    # the i8 exponent's whole range
# STATUS v2: version 1's fields with camera u8 after t_us
SERIAL_STATUS_V2_PAYLOAD = struct.Struct("<IIBHHBHI")
SERIAL_STATUS_V2_PAYLOAD_SIZE = 20
# ESTIMATE v2: seq u32, t_us u32, flags u8, cameras u8 (bit i: camera i contributed),
# n_cameras u8 (1 or 2), reserved u8 (0), axis_cdeg i16 (body frame, (-90, 90] deg), rate_ddps i16
SERIAL_ESTIMATE_PAYLOAD = struct.Struct("<IIBBBBhh")
SERIAL_ESTIMATE_PAYLOAD_SIZE = 16
ESTIMATE_AXIS_MAX_DEG = 90.0        # the fused axis azimuth is in (-90, 90] deg of body X


def serial_wire_size(payload_size: int) -> int:
    """Bytes on the line for one record: COBS(type, version, payload, crc) and the 0x00 delimiter
    (the longest COBS can make it)."""
    body = SERIAL_HEADER.size + payload_size + SERIAL_CRC.size
    return body + 1 + body // SERIAL_COBS_BLOCK + len(SERIAL_DELIMITER)


def serial_v2_bytes_per_s(cameras: int, n_extra: int = SERIAL_N_EXTRA, fps: float = SENSOR_FPS) -> float:
    """The whole v2 serial stream: per frame a CELLS record per camera and one ESTIMATE, and one
    STATUS per camera per second."""
    cells = serial_wire_size(SERIAL_CELLS_V2_PAYLOAD_SIZE + SERIAL_EXTRA_SIZE * n_extra)
    per_frame = cameras * cells + serial_wire_size(SERIAL_ESTIMATE_PAYLOAD_SIZE)
    return fps * per_frame + cameras * serial_wire_size(SERIAL_STATUS_V2_PAYLOAD_SIZE) / SERIAL_STATUS_PERIOD_S


# --- 4.2 UDP: camera daemon -> ground station -------------------------------------------------
GS_PORT = 5005                      # default ground-station port
DAEMON_PORT = 5006                  # default camera-daemon (control) port

UDP_MAGIC = b"VSCD"
UDP_VERSION = 1
UDP_KIND_FRAGMENT = 1
UDP_KIND_STATUS = 2                 # JSON payload, one datagram
UDP_KIND_ACK = 3                    # control ack, JSON payload
UDP_HEADER_SIZE = 24
UDP_MAX_PAYLOAD = 1400              # no IP fragmentation; fragment i carries [1400 i, 1400 i + n)
MAX_FRAME_LEN = 4 * 1024 * 1024     # 4 MiB

# magic 4s, version u8, kind u8, frag_index u16, frag_count u16, frame_id u32, frame_len u32,
# frame_crc32 u32 (zlib.crc32 of the whole frame), reserved u16 (0)
UDP_HEADER = struct.Struct("<4sBBHHIIIH")

# version 2 (docs/icd.md section 8): forward error correction, a head datagram per frame, a CRC per datagram
UDP_VERSION_V2 = 2
UDP_KIND_HEAD = 4                   # v2: the frame's META and CELLS on their own, sent UDP_HEAD_COPIES times
# magic 4s, version u8, kind u8, shard u16, n_data u16, frame_id u32, frame_len u32, frame_crc32 u32,
# n_parity u16, blocks u8, reserved u8 (0); then datagram_crc32 u32 over these 26 bytes and the payload
UDP_V2_HEADER = struct.Struct("<4sBBHHIIIHBB")
UDP_V2_CRC = struct.Struct("<I")
UDP_V2_HEADER_SIZE = 30
UDP_HEAD_COPIES = 2                 # the head before the frame's fragments and again after its parity
FEC_PERCENT_RANGE = (0, 100)        # parity shards = ceil(data shards * fec / 100): at most one per data shard
DEFAULT_FEC_PERCENT = 20            # chosen from benchmarks/bench_links.py (docs/standin.md, "A link that survives a lossy radio")
FEC_BLOCK_DATA = 64                 # sender policy: blocks = ceil(data shards / 64) (receivers read it from the header)

SECTION_HEADER = struct.Struct("<BBI")      # id u8 | reserved u8 | len u32, then data[len]
SECTION_META = 1
SECTION_IMAGE_RAW = 2
SECTION_IMAGE_JPEG = 3
SECTION_FLOW = 4
SECTION_CELLS = 5
SECTION_TRANSLATION = 6             # the sensor's v/D (camera frame, rad/s): 3 x f32

META = struct.Struct("<IQffHHB")            # seq, t_us u64, gain, exposure_us, width, height, camera
FLOW_HEADER = struct.Struct("<B3xfHH")      # stride u8, 3 pad bytes, scale f32, h u16, w u16
FLOW_SAMPLE_DTYPE = "<i2"                   # then i16[2][h][w]: component 0 rightward, 1 downward
FLOW_RAW_MAX = 2**15 - 1                    # the encoder maps max |value| to at most this
UDP_CELLS = struct.Struct(f"<{N_DENDRITES}f{N_AXON}fff")   # dendrites, axon, axis_deg, rate_dps
UDP_TRANSLATION = struct.Struct("<3f")                        # v/D x, y, z (camera frame), rad/s

# --- UDP version 2 (docs/icd.md section 8): forward error correction over a frame's fragments -----
FEC_GF_POLY = 0x11D                 # GF(2^8) = GF(2)[x] / (x^8 + x^4 + x^3 + x^2 + 1)
FEC_X0 = 128                        # Cauchy matrix C[j, i] = 1 / ((FEC_X0 + j) XOR i): parity row j, data shard i
FEC_MAX_BLOCK_DATA = 128            # data shards per block (y_i = i < FEC_X0)
FEC_MAX_BLOCK_PARITY = 128          # parity shards per block (x_j = FEC_X0 + j < 256)

# Receiver policy for reassembly (design decisions of this project, not wire fields).
REASSEMBLY_MAX_IN_FLIGHT = 8        # frames being assembled at once; the oldest is evicted
REASSEMBLY_TIMEOUT_S = 0.5          # an incomplete frame is dropped this long after its first fragment

# --- 4.3 UDP control: ground station -> camera daemon ------------------------------------------
CONTROL_MAX_BYTES = UDP_MAX_PAYLOAD  # one UTF-8 JSON object per datagram, at most 1400 bytes
SUBSCRIBE_INTERVAL_S = 1.0          # the ground station repeats "subscribe" this often
SUBSCRIPTION_TIMEOUT_S = 5.0        # the daemon stops streaming this long after the last one
CMD_SUBSCRIBE = "subscribe"
CMD_SET = "set"
CMD_STATUS = "status"
# the settings of "set", in the order the ground station writes them; "fec" is ICD v2 (docs/icd.md 8.6)
SET_STREAM_KEYS = ("stream_fps", "image", "jpeg_quality", "flow_stride", "fec")
IMAGE_ENCODINGS = ("raw", "jpeg")
DEFAULT_STREAM_FPS = 12.0
DEFAULT_IMAGE_ENCODING = "raw"
DEFAULT_JPEG_QUALITY = 80
DEFAULT_FLOW_STRIDE = 4
# Validation ranges of the "set" command (design decisions; the ICD gives examples only).
PORT_RANGE = (1, 65535)
STREAM_FPS_MAX = SENSOR_FPS         # never faster than the sensor frame rate
JPEG_QUALITY_RANGE = (1, 100)
FLOW_STRIDE_RANGE = (1, 255)        # stride travels as u8 in the FLOW section

# --- 4.4 CAN: FPGA -> ARM ---------------------------------------------------------------------
CAN_BITRATE = 1_000_000
CAN_BASE_ID = 0x100                 # identifier = 0x100 + 0x10 * camera + k (11-bit)
CAN_CAMERA_STRIDE = 0x10
CAN_FRAMES_PER_CAMERA_FRAME = 7     # k = 0..6
CAN_DLC = 8
CAN_FIRST = struct.Struct("<Ii")    # k = 0: seq u32, VS1 i32
CAN_PAIR = struct.Struct("<ii")     # k = 1..6: two cells (VS2,VS3 .. VS10,HSN .. HSE,HSS)
# v2: k = 0..6 do not change; k = 7.. carry the N_SUMS gradient sums of the same camera frame in block
# floating point (one i8 exponent, N_SUMS i16 mantissas), sent *before* that frame's k = 0:
#   first sums frame   exponent i8 | seq & 0xFF u8 | mantissas       (CAN_SUMS_HEAD, then 3 x i16)
#   then               mantissas, 4 x i16 a frame; the last frame's unused bytes are reserved (0)
CAN_SUMS_FIRST_K = CAN_FRAMES_PER_CAMERA_FRAME          # 7
CAN_SUMS_HEAD = struct.Struct("<bB")                    # exponent i8, seq low byte u8
CAN_SUMS_SEQ_MASK = 0xFF                                # the seq low byte ties the sums to their k = 0
CAN_MANTISSA = struct.Struct("<h")


def _sums_split(n: int) -> tuple[int, ...]:
    """Mantissas per sums frame: what fits after the head in the first, CAN_DLC / 2 in each next one."""
    split = [min(n, (CAN_DLC - CAN_SUMS_HEAD.size) // CAN_MANTISSA.size)]
    while sum(split) < n:
        split.append(min(n - sum(split), CAN_DLC // CAN_MANTISSA.size))
    return tuple(split)


CAN_SUMS_SPLIT = _sums_split(N_SUMS)                    # (3, 4, 3)
CAN_SUMS_FRAMES = len(CAN_SUMS_SPLIT)                   # 3: k = 7, 8, 9
CAN_SUMS_K = range(CAN_SUMS_FIRST_K, CAN_SUMS_FIRST_K + CAN_SUMS_FRAMES)
# v2, later senders: k = 10, 11 carry a third of the 18 translation sums (one group of GROUP_SIZE, the
# group the frame's seq mod 3), after k = 9 and before k = 0, in block floating point of their own:
#   k = 10   exponent i8 | seq & 0xFF u8 | mantissas 0..2       (CAN_SUMS_HEAD, then 3 x i16)
#   k = 11   mantissas 3..5 | group u8 | reserved u8 (0)        (CAN_TRANSLATION_TAIL)
CAN_TRANSLATION_FIRST_K = CAN_SUMS_FIRST_K + CAN_SUMS_FRAMES          # 10
CAN_TRANSLATION_SPLIT = (3, 3)
CAN_TRANSLATION_FRAMES = len(CAN_TRANSLATION_SPLIT)                   # 2: k = 10, 11
CAN_TRANSLATION_TAIL = struct.Struct("<3hBB")                         # k = 11: mantissas, group, reserved
CAN_FRAMES_PER_CAMERA_FRAME_V2 = CAN_FRAMES_PER_CAMERA_FRAME + CAN_SUMS_FRAMES   # 10
CAN_FRAMES_WITH_TRANSLATION = CAN_FRAMES_PER_CAMERA_FRAME_V2 + CAN_TRANSLATION_FRAMES   # 12
CAN_RESERVED_K = range(CAN_FRAMES_WITH_TRANSLATION, CAN_CAMERA_STRIDE)     # k = 12..15: reserved
# Worst-case length of a standard (11-bit) data frame with CAN_DLC bytes, in bits: 34 + 8 n bits
# are stuffed (SOF, identifier, RTR, IDE, r0, DLC, data, CRC), at most one stuff bit per 4 after
# the first; 13 are not (CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 interframe space).
CAN_STUFFED_BITS = 34 + 8 * CAN_DLC
CAN_FRAME_BITS_WORST = CAN_STUFFED_BITS + 13 + (CAN_STUFFED_BITS - 1) // 4     # 135
CAN_BUS_BUDGET = 0.6                # at most 60 % load per camera bus at 350 frames/s
CAN_MAX_FRAMES_PER_CAMERA_FRAME = 12    # the most frames per camera frame within that budget


def can_id(camera: int, k: int) -> int:
    """The 11-bit identifier of frame k of a camera frame from `camera`."""
    return CAN_BASE_ID + CAN_CAMERA_STRIDE * camera + k


# The stated sizes and the layouts must agree; a typo in a format fails at import, not on the wire.
assert SERIAL_CELLS_PAYLOAD.size == SERIAL_CELLS_PAYLOAD_SIZE
assert SERIAL_CELLS_V2_HEAD.size == SERIAL_CELLS_V2_HEAD_SIZE
assert SERIAL_CELLS_V2_PAYLOAD.size == SERIAL_CELLS_V2_PAYLOAD_SIZE \
    == SERIAL_CELLS_V2_HEAD_SIZE + 2 * (N_DENDRITES + N_AXON) + 2 + 2
assert SERIAL_CELLS_V2_N_EXTRA_OFFSET == struct.calcsize("<IIBBBB")
assert SERIAL_STATUS_V2_PAYLOAD.size == SERIAL_STATUS_V2_PAYLOAD_SIZE == SERIAL_STATUS_PAYLOAD_SIZE + 1
assert SERIAL_ESTIMATE_PAYLOAD.size == SERIAL_ESTIMATE_PAYLOAD_SIZE
assert SERIAL_BYTES_S == 92_160 and SERIAL_BUDGET_BYTES_S == 73_728
# SERIAL_MAX_EXTRA is the largest n_extra whose two-camera stream stays within the budget
assert serial_v2_bytes_per_s(N_CAMERAS, SERIAL_MAX_EXTRA) <= SERIAL_BUDGET_BYTES_S \
    < serial_v2_bytes_per_s(N_CAMERAS, SERIAL_MAX_EXTRA + 1)
assert 0 <= SERIAL_N_EXTRA <= SERIAL_MAX_EXTRA <= 255
assert UDP_HEADER.size == UDP_HEADER_SIZE
assert UDP_V2_HEADER.size + UDP_V2_CRC.size == UDP_V2_HEADER_SIZE
assert FEC_BLOCK_DATA <= FEC_MAX_BLOCK_DATA and FEC_BLOCK_DATA * FEC_PERCENT_RANGE[1] // 100 <= FEC_MAX_BLOCK_PARITY
assert CAN_FIRST.size == CAN_PAIR.size == CAN_DLC
assert 1 + N_DENDRITES == 2 * CAN_FRAMES_PER_CAMERA_FRAME    # seq + 13 cells fill 7 frames
assert CAN_FRAME_BITS_WORST == 135
assert CAN_MAX_FRAMES_PER_CAMERA_FRAME * CAN_FRAME_BITS_WORST * SENSOR_FPS <= CAN_BUS_BUDGET * CAN_BITRATE \
    < (CAN_MAX_FRAMES_PER_CAMERA_FRAME + 1) * CAN_FRAME_BITS_WORST * SENSOR_FPS
assert CAN_FRAMES_PER_CAMERA_FRAME <= CAN_MAX_FRAMES_PER_CAMERA_FRAME <= CAN_CAMERA_STRIDE
assert sum(CAN_SUMS_SPLIT) == N_SUMS and CAN_SUMS_SPLIT[0] * CAN_MANTISSA.size + CAN_SUMS_HEAD.size <= CAN_DLC
assert CAN_FRAMES_WITH_TRANSLATION <= CAN_MAX_FRAMES_PER_CAMERA_FRAME     # the sums fit the 60 % bus budget
assert sum(CAN_TRANSLATION_SPLIT) == GROUP_SIZE and CAN_TRANSLATION_TAIL.size == CAN_DLC
assert CAN_SUMS_HEAD.size + 2 * CAN_TRANSLATION_SPLIT[0] == CAN_DLC
assert N_SUMS <= SERIAL_MAX_EXTRA                       # ... and the 80 % serial budget with two cameras
assert FLOW_HEADER.size == 12 and META.size == 25 and UDP_CELLS.size == 4 * (N_DENDRITES + N_AXON + 2)
