"""Malformed input: every failure is a DecodeError (a ValueError) with a clear message, never a crash or over-read."""

from __future__ import annotations

import struct

import numpy as np
import pytest

import msg_adapters as ma
from e2depth_ros.errors import DecodeError
from msg_adapters.cdr import CdrWriter

#: every test runs on the compiled scans and on the numpy fallback
pytestmark = pytest.mark.usefixtures("decoder_path")


def messages(batch_of):
    batch = batch_of(6, seed=9)
    evt3 = batch.slice(0, 6)
    yield ma.DVS_EVENT_ARRAY, ma.encode_event_array(batch)
    yield ma.DVS_EVENT_ARRAY_ROS1, ma.encode_event_array_ros1(batch)
    for encoding in ma.ENCODERS:
        b = evt3 if encoding != "evt3" else type(batch)(batch.x, batch.y, batch.t - batch.t[0], batch.p, 346, 260)
        yield ma.EVENT_PACKET, ma.encode_event_packet(b, encoding)


def test_every_truncation_raises_decode_error(batch_of):
    """Each proper prefix of valid messages either fails cleanly or (for whole-word cuts) decodes fewer events."""
    for type_name, raw in messages(batch_of):
        full = len(ma.decode(type_name, raw))
        for cut in range(len(raw)):
            try:
                got = ma.decode(type_name, raw[:cut])
            except DecodeError:
                continue
            pytest.fail(f"{type_name}: prefix of {cut}/{len(raw)} bytes decoded to {len(got)} of {full} events")


def test_truncated_header_names_the_field(batch_of):
    """Header scalars are unpacked together, but a cut inside them still names the exact field and byte."""
    raw = ma.encode_event_array(batch_of(2, seed=3))  # frame_id "davis_left": height at byte 28, width at 32
    for cut, field, at in [
        (30, "height", 28),
        (34, "width", 32),
        (38, "events count", 36),
        (10, "header.stamp.nanosec", 8),
    ]:
        with pytest.raises(DecodeError, match=f"truncated at byte {at} reading {field}: needs 4 bytes"):
            ma.decode(ma.DVS_EVENT_ARRAY, raw[:cut])


def test_decode_error_is_a_value_error():
    with pytest.raises(ValueError, match="shorter than the 4-byte CDR encapsulation header"):
        ma.decode(ma.DVS_EVENT_ARRAY, b"\x00\x01")


def test_lying_event_count(batch_of):
    raw = bytearray(ma.encode_event_array(batch_of(4, seed=1)))
    count_at = len(raw) - (13 + 16 * 3) - 4
    assert struct.unpack_from("<I", raw, count_at)[0] == 4
    for lie, what in [(5, "needs .* bytes, only"), (2, "bytes left after 2 events"), (2**32 - 1, "needs")]:
        struct.pack_into("<I", raw, count_at, lie)
        with pytest.raises(DecodeError, match=what):
            ma.decode(ma.DVS_EVENT_ARRAY, bytes(raw))


def test_trailing_garbage_is_rejected(batch_of):
    raw = ma.encode_event_array(batch_of(3, seed=2))
    assert len(ma.decode(ma.DVS_EVENT_ARRAY, raw + b"\0" * 3)) == 3  # alignment padding is fine
    with pytest.raises(DecodeError, match="wrong length or lying count"):
        ma.decode(ma.DVS_EVENT_ARRAY, raw + b"\0" * 64)
    ros1 = ma.encode_event_array_ros1(batch_of(3, seed=2))
    with pytest.raises(DecodeError, match=r"ROS 1.*wrong length"):
        ma.decode(ma.DVS_EVENT_ARRAY_ROS1, ros1 + b"\0")


def test_lying_string_length():
    writer = CdrWriter()
    writer.i32(0)
    writer.u32(0)
    writer.u32(1000)  # frame_id length far beyond the buffer
    raw = writer.getvalue() + b"cam\0"
    with pytest.raises(DecodeError, match=r"truncated at byte 16 reading header\.frame_id"):
        ma.decode(ma.DVS_EVENT_ARRAY, raw)
    writer = CdrWriter()
    writer.i32(0)
    writer.u32(0)
    writer.u32(3)
    raw = writer.getvalue() + b"cam" + bytes(12)
    with pytest.raises(DecodeError, match="not NUL-terminated"):
        ma.decode(ma.DVS_EVENT_ARRAY, raw)


def test_unsupported_encapsulation(batch_of):
    raw = bytearray(ma.encode_event_array(batch_of(2)))
    raw[1] = 0x03  # PL_CDR_LE
    with pytest.raises(DecodeError, match="unsupported CDR encapsulation 0x0003"):
        ma.decode(ma.DVS_EVENT_ARRAY, bytes(raw))


def test_unknown_type_and_encoding(batch_of):
    with pytest.raises(DecodeError, match="unknown event message type 'sensor_msgs/msg/Image'"):
        ma.decode("sensor_msgs/msg/Image", b"")
    with pytest.raises(DecodeError, match="unknown encoding 'trigger'"):
        ma.encode_event_packet(batch_of(1), "trigger")
    raw = ma.encode_event_packet(batch_of(3), "mono")
    bad = raw.replace(b"mono\0", b"mone\0")
    with pytest.raises(DecodeError, match=r"unknown encoding 'mone' \(known: evt3, libcaer, libcaer_cmp, mono\)"):
        ma.decode(ma.EVENT_PACKET, bad)


@pytest.mark.parametrize(
    ("encoding", "what"),
    [
        ("evt3", "16-bit words"),
        ("libcaer_cmp", "16-bit words"),
        ("libcaer", "8-byte events"),
        ("mono", "8-byte events"),
    ],
)
def test_payload_of_wrong_length(packet_of, encoding, what):
    with pytest.raises(DecodeError, match=f"{encoding}: payload of 5 bytes is not a whole number of {what}"):
        ma.decode(ma.EVENT_PACKET, packet_of(encoding, bytes(5)))


def test_evt3_unsupported_code_and_state_unchanged(packet_of):
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    bad = np.array([8 << 12 | 1, 6 << 12 | 2, 9 << 12], "<u2").tobytes()
    with pytest.raises(DecodeError, match="evt3: unsupported code 9 at word 2 of 3"):
        decoder.decode(packet_of("evt3", bad))
    # the failed packet did not mark the time valid: an event without time words is not emitted
    assert len(decoder.decode(packet_of("evt3", np.array([2 << 12 | 5], "<u2").tobytes()))) == 0


@pytest.mark.parametrize("code", range(16))
def test_evt3_every_code_is_accepted_or_rejected_as_upstream(packet_of, code):
    """Codes 1, 9, 11, 12 and 13 are not evt3 tokens; all others decode (the check is a bit-mask shift)."""
    payload = np.array([8 << 12 | 1, 6 << 12 | 2, 0 << 12 | 3, code << 12], "<u2").tobytes()
    if code in (1, 9, 11, 12, 13):
        with pytest.raises(DecodeError, match=f"evt3: unsupported code {code} at word 3 of 4"):
            ma.decode(ma.EVENT_PACKET, packet_of("evt3", payload))
    else:
        ma.decode(ma.EVENT_PACKET, packet_of("evt3", payload))


def test_libcaer_negative_timestamp(packet_of):
    payload = np.array([(1 << 17) | 1, -5], "<i4").tobytes()
    with pytest.raises(DecodeError, match=r"libcaer: negative timestamp -5 µs at event 0"):
        ma.decode(ma.EVENT_PACKET, packet_of("libcaer", payload))


def test_lying_payload_length(packet_of):
    raw = bytearray(packet_of("mono", bytes(16)))
    struct.pack_into("<I", raw, len(raw) - 20, 24)
    with pytest.raises(DecodeError, match="events count 24 needs 24 bytes, only 16 left"):
        ma.decode(ma.EVENT_PACKET, bytes(raw))


def test_big_endian_flag_means_payload_byte_order(batch_of, same_events):
    """is_bigendian swaps the payload words only; flipping the flag on LE words gives other events."""
    batch = batch_of(30, seed=3)
    raw = bytearray(ma.encode_event_packet(batch, "libcaer"))
    flag_at = raw.index(b"libcaer\0") + len(b"libcaer\0")
    assert raw[flag_at] == 0
    raw[flag_at] = 1
    with pytest.raises(DecodeError, match="libcaer: negative timestamp"):
        ma.decode(ma.EVENT_PACKET, bytes(raw))  # byte-swapped µs counters set the sign bit
    flipped = ma.decode(ma.EVENT_PACKET, ma.encode_event_packet(batch, "mono").replace(b"mono\0\0", b"mono\0\1"))
    assert flipped.dropped > 0 or not np.array_equal(flipped.x, batch.x)
    same_events(ma.decode(ma.EVENT_PACKET, ma.encode_event_packet(batch, "libcaer", big_endian=True)), batch)


def test_empty_messages(batch_of):
    empty = batch_of(0)
    for encoding in ma.ENCODERS:
        got = ma.decode(ma.EVENT_PACKET, ma.encode_event_packet(empty, encoding))
        assert len(got) == 0
        assert (got.width, got.height) == (346, 260)
    assert len(ma.decode(ma.DVS_EVENT_ARRAY, ma.encode_event_array(empty))) == 0


def test_encoders_refuse_unrepresentable_events(batch_of):
    batch = batch_of(3)
    with pytest.raises(ValueError, match="libcaer_cmp needs time-sorted µs offsets"):
        ma.encode_event_packet(batch, "libcaer_cmp", time_base=int(batch.t[-1]) + 1000)
    with pytest.raises(ValueError, match=r"mono needs t - time_base in \[0, 2\^32\) ns"):
        ma.encode_event_packet(batch, "mono", time_base=int(batch.t[0]) - 5 * 10**9)
    with pytest.raises(ValueError, match="evt3 cannot encode a time jump"):
        t = np.array([0, 20 * 10**9], np.int64)
        ma.encode_event_packet(type(batch)(batch.x[:2], batch.y[:2], t, batch.p[:2], 346, 260), "evt3")


@pytest.mark.parametrize("encoding", ["libcaer_cmp", "libcaer", "mono", "evt3"])
@pytest.mark.parametrize("time_base", [2**62 + 1, 2**63 - 10, 2**63 + 7, 2**64 - 1])
def test_time_base_beyond_int64_event_time(batch_of, encoding, time_base):
    """A u64 time_base that int64 ns cannot hold must not overflow or wrap to negative times."""
    batch = batch_of(4, seed=5)
    if encoding == "evt3":
        batch = type(batch)(batch.x, batch.y, batch.t - batch.t[0], batch.p, batch.width, batch.height)
    marker = 0x0123456789ABCDEF  # a time_base whose bytes cannot occur elsewhere in the message
    try:
        raw = ma.encode_event_packet(batch, encoding, time_base=marker)
    except ValueError:  # formats that store offsets from time_base: use the real one and patch it
        marker = 0 if encoding == "evt3" else int(batch.t[0])
        raw = ma.encode_event_packet(batch, encoding, time_base=marker)
    at = raw.find(struct.pack("<Q", marker), 24)
    assert at > 0
    bad = raw[:at] + struct.pack("<Q", time_base) + raw[at + 8 :]
    with pytest.raises(DecodeError, match="time_base"):
        ma.decode(ma.EVENT_PACKET, bad)
