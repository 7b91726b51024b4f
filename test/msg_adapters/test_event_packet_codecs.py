"""event_camera_msgs/msg/EventPacket: every encoding round-trips; token decoders match a slow reference."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import msg_adapters as ma
from e2depth_ros.types import EventBatch
from msg_adapters import tokens
from msg_adapters.evt3 import Evt3Decoder
from msg_adapters.libcaer_cmp import LibcaerCmpDecoder

ENCODINGS = ["evt3", "libcaer_cmp", "libcaer", "mono"]
#: the decoding tests run on the compiled scans and on the numpy fallback
on_both_paths = pytest.mark.usefixtures("decoder_path")


def evt3_batch(batch: EventBatch) -> EventBatch:
    """Same events on a sensor clock starting near 0 (evt3 carries no absolute time)."""
    t = batch.t - (batch.t[0] if len(batch) else 0) + 3_000_000
    return EventBatch(batch.x, batch.y, t, batch.p, batch.width, batch.height, "cam")


@on_both_paths
@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize("n", [0, 1, 500])
def test_roundtrip_and_rosbags_envelope(typestore, batch_of, same_events, encoding, big_endian, n):
    batch = batch_of(n, seed=n + 1)
    if encoding == "evt3":
        batch = evt3_batch(batch)
    raw = ma.encode_event_packet(batch, encoding, seq=7, big_endian=big_endian)
    got = ma.decode(ma.EVENT_PACKET, raw)
    same_events(got, batch)
    msg = typestore.deserialize_cdr(raw, ma.EVENT_PACKET)
    assert (msg.encoding, msg.seq, msg.is_bigendian, msg.width) == (encoding, 7, big_endian, batch.width)
    assert msg.header.frame_id == got.frame_id == batch.frame_id
    assert typestore.serialize_cdr(msg, ma.EVENT_PACKET) == raw
    assert_same = typestore.serialize_cdr(msg, ma.EVENT_PACKET, little_endian=False)
    same_events(ma.decode(ma.EVENT_PACKET, assert_same), batch)


@on_both_paths
@pytest.mark.parametrize("encoding", ENCODINGS)
def test_matches_rclpy_serialization(rclpy_types, batch_of, same_events, encoding):
    serialize_message, deserialize_message, _, event_packet = rclpy_types
    batch = batch_of(64, seed=11)
    if encoding == "evt3":
        batch = evt3_batch(batch)
    raw = ma.encode_event_packet(batch, encoding, seq=3)
    msg = deserialize_message(raw, event_packet)
    assert (msg.encoding, msg.seq, msg.width, msg.height) == (encoding, 3, batch.width, batch.height)
    assert msg.time_base == (0 if encoding == "evt3" else int(batch.t[0]))
    assert bytes(msg.events) == raw[-len(msg.events) :]
    # rclpy's serializer leaves pad bytes uninitialised, so compare decoded events, not bytes
    same_events(ma.decode(ma.EVENT_PACKET, serialize_message(msg)), batch)


@on_both_paths
def test_libcaer_time_base_and_rollover(batch_of, same_events):
    batch = batch_of(200, seed=2)
    # offsets from time_base start 20 ms before the 31-bit µs counter wraps, so it wraps inside the packet
    time_base = int(batch.t[0]) - ((1 << 31) - 20_000) * 1000
    raw = ma.encode_event_packet(batch, "libcaer", time_base=time_base)
    ts = np.frombuffer(raw[-8 * len(batch) :], "<i4")[1::2]
    assert (np.diff(ts) < 0).sum() == 1
    same_events(ma.decode(ma.EVENT_PACKET, raw), batch)


@on_both_paths
def test_evt3_stream_state_and_rollover_across_packets(batch_of, same_events):
    """Split a stream that crosses the 24-bit µs wrap into packets; only a StreamDecoder gets it right."""
    batch = batch_of(3000, seed=4)
    t = np.sort(np.random.default_rng(4).integers(16_000_000, 18_000_000, 3000)) * 1000  # 16 s .. 18 s
    stream = EventBatch(batch.x, batch.y, t.astype(np.int64), batch.p, batch.width, batch.height)
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    cuts = [0, 1000, 1001, 2500, 3000]
    parts = []
    for seq, (lo, hi) in enumerate(itertools.pairwise(cuts)):
        parts.append(decoder.decode(ma.encode_event_packet(stream.slice(lo, hi), "evt3", seq=seq)))
    same_events(EventBatch.concat(parts), stream)
    assert decoder.seq_gaps == 0
    # a fresh decoder per packet loses the rollover of the later packets
    fresh = ma.decode(ma.EVENT_PACKET, ma.encode_event_packet(stream.slice(2500, 3000), "evt3"))
    assert not np.array_equal(fresh.t, stream.t[2500:])


@on_both_paths
def test_seq_gaps_are_counted(batch_of):
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    batch = batch_of(5, seed=1)
    for seq in (0, 1, 5, 6):
        decoder.decode(ma.encode_event_packet(batch, "libcaer_cmp", seq=seq))
    assert decoder.seq_gaps == 1


# ---------------------------------------------------------------- slow reference decoders
def ref_evt3(words: list[int], state: dict, width: int, height: int) -> list[tuple[int, int, int, int]]:
    """Per-word port of upstream evt3 semantics (time in ns), mutating ``state``."""
    out = []
    i = 0
    if not state["valid"]:
        seen_high = False
        while i < len(words) and not state["valid"]:
            code, v = words[i] >> 12, words[i] & 0xFFF
            if code == 6:
                state["low"] = v
                state["valid"] = seen_high
            elif code == 8:
                state["high"] = ref_high(v, state["high"])
                seen_high = True
            i += 1
    for w in words[i:]:
        code, v = w >> 12, w & 0xFFF
        t = (state["high"] | state["low"]) * 1000
        if code == 0:
            state["y"] = v & 0x7FF
        elif code == 2:
            if (v & 0x7FF) < width and state["y"] < height:
                out.append((v & 0x7FF, state["y"], t, (v >> 11) & 1))
        elif code == 3:
            state["base"], state["pol"] = v & 0x7FF, (v >> 11) & 1
        elif code in (4, 5):
            nbits = 12 if code == 4 else 8
            for b in range(nbits):
                if v >> b & 1 and state["base"] + b < width and state["y"] < height:
                    out.append((state["base"] + b, state["y"], t, state["pol"]))
            state["base"] += nbits
        elif code == 6:
            state["low"] = v
        elif code == 8:
            state["high"] = ref_high(v, state["high"])
    return out


def ref_high(v: int, high: int) -> int:
    last = (high >> 12) & 0xFFF
    if v < last and last - v > 10:
        high += 1 << 24
    return (high & ~((1 << 24) - 1)) | (v << 12)


def ref_libcaer_cmp(words: list[int], state: dict, time_base: int, width: int, height: int) -> list[tuple]:
    out = []
    high = low = 0
    for w in words:
        code, v = w >> 12, w & 0xFFF
        t = time_base + ((high | low) * 1000)
        if code == 0:
            high = v << 12
        elif code == 1:
            low = v
        elif code == 2:
            state["x"] = v & 0x7FF
        elif code == 3:
            if state["x"] < width and (v & 0x7FF) < height:
                out.append((state["x"], v & 0x7FF, t, (v >> 11) & 1))
        elif code == 4:
            state["base"], state["pol"] = v & 0x7FF, (v >> 11) & 1
        elif code == 5:
            for b in range(8):
                if v >> b & 1 and state["x"] < width and state["base"] + b < height:
                    out.append((state["x"], state["base"] + b, t, state["pol"]))
            state["base"] += 8
    return out


def random_words(rng: np.random.Generator, codes: list[int], n: int) -> list[int]:
    """A random token stream over ``codes`` with small coordinates (so some fall outside 40x30)."""
    picked = rng.choice(codes, n)
    values = rng.integers(0, 1 << 12, n)
    coords = rng.integers(0, 48, n) | (rng.integers(0, 2, n) << 11)
    is_coord = np.isin(picked, [0, 2, 3, 4]) if codes[0] == 0 and 8 in codes else np.isin(picked, [2, 3, 4])
    values = np.where(is_coord, coords, values)
    return [int(c) << 12 | int(v) for c, v in zip(picked, values, strict=True)]


def as_tuples(batch: EventBatch) -> list[tuple]:
    return list(zip(batch.x.tolist(), batch.y.tolist(), batch.t.tolist(), ((batch.p + 1) // 2).tolist(), strict=True))


@pytest.fixture(params=["default", "numpy"])
def scan_backend(request, monkeypatch):
    """The numpy decoders' token scan runs on torch when installed; also check the numpy fallback."""
    if request.param == "numpy":
        monkeypatch.setattr(tokens, "_torch_cumsum", lambda: None)
    return request.param


#: (decoder path, numpy chunk size, numpy scan back end): the compiled scan, and the numpy decoders in every
#: chunking on both prefix-sum back ends
TOKEN_PATHS = [("compiled", None, "default"), *(("numpy", c, s) for c in (None, 7, 64) for s in ("default", "numpy"))]


@pytest.fixture(params=TOKEN_PATHS, ids=lambda p: "-".join(map(str, p)))
def token_path(request, monkeypatch, select_path):
    """One decoder configuration of :data:`TOKEN_PATHS` for the per-word reference tests."""
    path, chunk, scan = request.param
    select_path(path)
    if chunk:  # large packets are decoded in chunks of words with state carried between them
        monkeypatch.setattr(tokens, "CHUNK_WORDS", chunk)
    if scan == "numpy":
        monkeypatch.setattr(tokens, "_torch_cumsum", lambda: None)
    return request.param


#: evt3 token mixes: every code, and no vector words (the decoder's fast path)
EVT3_CODES = {
    "all": [0, 2, 2, 2, 3, 4, 5, 6, 6, 8, 10, 14, 7, 15],
    "no_vectors": [0, 2, 2, 2, 2, 2, 6, 6, 8, 10, 14, 7, 15],
}
#: libcaer_cmp token mixes: every code, and only time/address words (the decoder's fast path)
LIBCAER_CMP_CODES = {"all": [0, 1, 1, 2, 2, 3, 3, 3, 4, 5, 5, 6, 9], "no_vectors": [0, 1, 1, 2, 2, 3, 3, 3]}


@pytest.mark.parametrize("mix", sorted(EVT3_CODES))
@pytest.mark.parametrize("seed", range(6))
def test_evt3_vectorised_matches_reference(seed, mix, packet_of, token_path):
    rng = np.random.default_rng(seed)
    words = random_words(rng, EVT3_CODES[mix], 400)
    words[100] = 8 << 12 | 4095  # force a wrap later in the stream
    words[250] = 8 << 12 | 3
    state = {"valid": False, "high": 0, "low": 0, "y": 0, "base": 0, "pol": 0}
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    got, want = [], []
    for lo, hi in [(0, 37), (37, 38), (38, 300), (300, 400)]:
        chunk = words[lo:hi]
        want += ref_evt3(chunk, state, 40, 30)
        payload = np.array(chunk, "<u2").tobytes()
        got += as_tuples(decoder.decode(packet_of("evt3", payload, width=40, height=30)))
    assert len(want) > 50
    assert got == want


@pytest.mark.parametrize("mix", sorted(LIBCAER_CMP_CODES))
@pytest.mark.parametrize("seed", range(6))
def test_libcaer_cmp_vectorised_matches_reference(seed, mix, packet_of, token_path):
    rng = np.random.default_rng(100 + seed)
    words = random_words(rng, LIBCAER_CMP_CODES[mix], 400)
    state = {"x": 0, "base": 0, "pol": 0}
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    got, want = [], []
    for lo, hi in [(0, 120), (120, 121), (121, 400)]:
        want += ref_libcaer_cmp(words[lo:hi], state, 10**18, 40, 30)
        payload = np.array(words[lo:hi], "<u2").tobytes()
        got += as_tuples(decoder.decode(packet_of("libcaer_cmp", payload, time_base=10**18, width=40, height=30)))
    assert len(want) > 50
    assert got == want


def payload_events(decoder, words: list[int]) -> tuple[list[int], list[int], list[int]]:
    """(x, y, t) of one little-endian payload of ``words`` through ``decode_events`` on a 99x99 sensor."""
    payload = np.array(words, "<u2").tobytes()
    x, y, t, _, _ = decoder.decode_events(payload, 0, len(payload), 0, False, 99, 99)
    return x.tolist(), y.tolist(), t.tolist()


@on_both_paths
def test_reset_forgets_stream_state():
    decoder = Evt3Decoder()
    words = [8 << 12 | 1, 6 << 12 | 2, 0 << 12 | 5, 2 << 12 | 7]
    assert payload_events(decoder, words) == ([7], [5], [((1 << 12) | 2) * 1000])
    decoder.reset()
    assert payload_events(decoder, words[3:]) == ([], [], [])  # no valid time after a reset
    cmp = LibcaerCmpDecoder()
    payload_events(cmp, [2 << 12 | 9])
    assert payload_events(cmp, [3 << 12 | 1])[0] == [9]
    cmp.reset()
    assert payload_events(cmp, [3 << 12 | 1])[0] == [0]


@pytest.mark.parametrize("kinds", [(3,), (3, 5), (0, 2, 7)])
def test_counts_at_matches_per_kind_cumsum(kinds, scan_backend):
    """The packed single-scan counts equal one plain cumsum per kind, for one, two and three kinds."""
    rng = np.random.default_rng(len(kinds))
    code = rng.integers(0, 16, 1000).astype(np.uint8)
    at = np.sort(rng.integers(0, 1000, 300))
    got = tokens.counts_at(code, kinds, at)
    for kind, count in zip(kinds, got, strict=True):
        np.testing.assert_array_equal(count, np.cumsum(code == kind)[at])


@pytest.mark.parametrize(("encoding", "mix"), [("evt3", "all"), ("libcaer_cmp", "all"), ("evt3", "no_vectors")])
def test_stream_state_carries_between_compiled_and_numpy_decoders(encoding, mix, select_path):
    """The two paths keep the same state layout: hand it over every packet and still match the reference."""
    select_path("compiled")
    compiled = ma.DECODERS[encoding]()
    select_path("numpy")
    fallback = ma.DECODERS[encoding]()
    assert compiled._scan is not None and fallback._scan is None
    rng = np.random.default_rng(7)
    codes = EVT3_CODES[mix] if encoding == "evt3" else LIBCAER_CMP_CODES[mix]
    words = random_words(rng, codes, 600)
    state = {"valid": False, "high": 0, "low": 0, "y": 0, "base": 0, "pol": 0, "x": 0}
    time_base = 0 if encoding == "evt3" else 10**18
    got, want = [], []
    cuts = [0, 3, 50, 51, 200, 333, 334, 600]
    for k, (lo, hi) in enumerate(itertools.pairwise(cuts)):
        source, target = (compiled, fallback) if k % 2 else (fallback, compiled)
        target.state[:] = source.state
        if encoding == "evt3":
            want += ref_evt3(words[lo:hi], state, 40, 30)
        else:
            want += ref_libcaer_cmp(words[lo:hi], state, time_base, 40, 30)
        payload = np.array(words[lo:hi], "<u2").tobytes()
        x, y, t, p, _ = target.decode_events(payload, 0, len(payload), time_base, False, 40, 30)
        got += list(zip(x.tolist(), y.tolist(), t.tolist(), ((p + 1) // 2).tolist(), strict=True))
    assert len(want) > 50
    assert got == want


@pytest.mark.parametrize("encoding", ["evt3", "libcaer_cmp"])
def test_exactly_sized_output_blocks_hold_vector_packets(encoding, monkeypatch, packet_of, select_path):
    """Blocks of exactly the counted size (the bound of 12 or 8 per vector word does not fit): the exact count
    with its spare slot is right, or the candidate writes past the events would corrupt the first events."""
    select_path("compiled")
    monkeypatch.setattr(ma.backend, "ARENA_EVENTS", 1)
    rng = np.random.default_rng(21)
    if encoding == "evt3":  # extra vector words, and a full VECT_12 right after the first valid time
        words = random_words(rng, [*EVT3_CODES["all"], 4, 5, 5], 300)
        words[:3] = [8 << 12 | 1, 6 << 12 | 2, 4 << 12 | 0xFFF]
    else:
        words = random_words(rng, [*LIBCAER_CMP_CODES["all"], 5, 5], 300)
        words[:3] = [2 << 12 | 1, 5 << 12 | 0xFF, 0]
    state = {"valid": False, "high": 0, "low": 0, "y": 0, "base": 0, "pol": 0, "x": 0}
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    got, want = [], []
    for lo, hi in [(0, 100), (100, 101), (101, 300)]:
        if encoding == "evt3":
            want += ref_evt3(words[lo:hi], state, 2048, 2048)
        else:
            want += ref_libcaer_cmp(words[lo:hi], state, 0, 2048, 2048)
        payload = np.array(words[lo:hi], "<u2").tobytes()
        got += as_tuples(decoder.decode(packet_of(encoding, payload, width=2048, height=2048)))
    assert len(want) > 300
    assert got == want
