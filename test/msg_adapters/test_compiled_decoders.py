"""The compiled-scan machinery: path selection, output blocks, input buffers, fast envelopes, cache location."""

from __future__ import annotations

import dataclasses
import pickle
import struct
import weakref
from pathlib import Path

import numpy as np
import pytest

import msg_adapters as ma
from e2depth_ros import types
from e2depth_ros.errors import DecodeError
from e2depth_ros.types import EventBatch
from msg_adapters import backend, dvs, event_packet, geometry
from msg_adapters.cdr import CdrReader
from msg_adapters.evt3 import Evt3Decoder
from msg_adapters.libcaer_cmp import LibcaerCmpDecoder

ENCODINGS = ["evt3", "libcaer_cmp", "libcaer", "mono"]


def encodable(batch: EventBatch, encoding: str, start_ns: int = 2_000_000) -> EventBatch:
    """``batch`` on a sensor clock from ``start_ns`` for evt3 (which carries no absolute time), else unchanged."""
    if encoding != "evt3" or not len(batch):
        return batch
    t = batch.t - batch.t[0] + start_ns
    return EventBatch(batch.x, batch.y, t, batch.p, batch.width, batch.height, batch.frame_id)


def test_decoder_path_fixture_selects_the_implementation(decoder_path):
    """The fixture that runs the suites twice really switches: no scan on the numpy path, a scan otherwise."""
    for decoder in (Evt3Decoder(), LibcaerCmpDecoder()):
        assert (decoder._scan is not None) == (decoder_path == "compiled")
    assert (ma.StreamDecoder(ma.DVS_EVENT_ARRAY)._dvs_scan is not None) == (decoder_path == "compiled")
    assert backend.enabled() == (decoder_path == "compiled")


def test_compiled_scans_never_compile_on_a_call(select_path):
    """Explicit signatures: a call with unexpected argument types raises instead of compiling on the spot."""
    select_path("compiled")
    fn = backend.scan("mono").dispatcher
    state = np.zeros(backend.STATE_SIZE, np.int64)
    block = np.zeros(backend.EVENT_BYTES * 4, np.uint8)
    assert fn(bytes(16), 0, 16, 0, 10, 10, state, block, 0) == 2
    with pytest.raises(TypeError, match="No matching definition"):
        fn(bytes(16), 0, 16, 0, 10, 10, state, block.view(np.int8), 0)  # an output block of the wrong dtype
    assert len(fn.signatures) == 2  # bytes and uint8 arrays, both compiled ahead of any message


def test_scan_entry_points_decode_like_the_dispatcher_and_refuse_other_types(select_path):
    """run_scan calls the overloads' entry points directly: same result, and another item size still raises."""
    select_path("compiled")
    scan = backend.scan("mono")
    raw = ma.encode_event_packet(EventBatch(*(np.arange(3, dtype=d) for d in "HHqb"), 10, 10, "c"), "mono")
    *_, start, n = event_packet.envelope(raw)
    results = []
    for fn, buf in ((scan.dispatcher, raw), (scan.on_bytes, raw), (scan.on_array, np.frombuffer(raw, np.uint8))):
        state = np.zeros(backend.STATE_SIZE, np.int64)
        block = np.zeros(backend.EVENT_BYTES * 8, np.uint8)
        results.append((fn(buf, start, n, 5, 10, 10, state, block, 1), block.tolist()))
    assert results[0] == results[1] == results[2] and results[0][0] == 3
    state, block = np.zeros(backend.STATE_SIZE, np.int64), np.zeros(backend.EVENT_BYTES * 8, np.uint8)
    for bad in (np.frombuffer(raw, np.int16), np.frombuffer(raw, np.uint8).astype(np.int64)):
        with pytest.raises(TypeError, match="can't unbox array"):
            scan.on_array(bad, start, n, 0, 10, 10, state, block, 0)
    with pytest.raises(TypeError, match="can't unbox array"):
        scan.on_bytes(raw, start, n, 0, 10, 10, state, block.view(np.int16), 0)


@pytest.mark.usefixtures("decoder_path")
@pytest.mark.parametrize("encoding", [*ENCODINGS, "dvs"])
def test_every_buffer_type_decodes_the_same(batch_of, same_events, encoding):
    """bytes, bytearray, memoryview, writable, read-only and unaligned uint8 arrays all decode alike."""
    batch = encodable(batch_of(40, seed=8), encoding)
    if encoding == "dvs":
        type_name, raw = ma.DVS_EVENT_ARRAY, ma.encode_event_array(batch)
    else:
        type_name, raw = ma.EVENT_PACKET, ma.encode_event_packet(batch, encoding)
    shifted = np.frombuffer(b"\0" + raw, np.uint8)[1:]  # odd address: every word is unaligned
    assert shifted.ctypes.data % 2 == 1
    for buf in (raw, bytearray(raw), memoryview(raw), np.frombuffer(raw, np.uint8), np.array(bytearray(raw)), shifted):
        same_events(ma.StreamDecoder(type_name).decode(buf), batch)


@pytest.mark.usefixtures("decoder_path")
@pytest.mark.parametrize("encoding", [*ENCODINGS, "dvs"])
def test_out_of_sensor_events_are_dropped_and_counted(batch_of, encoding):
    """A sensor smaller than the coordinates: the outside events are removed and counted, never clamped."""
    batch = encodable(batch_of(300, seed=6), encoding)
    small = EventBatch(batch.x, batch.y, batch.t, batch.p, 100, 80, batch.frame_id)
    if encoding == "dvs":
        got = ma.decode(ma.DVS_EVENT_ARRAY, ma.encode_event_array(small))
    else:
        got = ma.decode(ma.EVENT_PACKET, ma.encode_event_packet(small, encoding))
    keep = (batch.x < 100) & (batch.y < 80)
    assert got.dropped == int((~keep).sum()) > 0
    for name in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(getattr(got, name), getattr(batch, name)[keep], err_msg=name)
    assert (got.width, got.height) == (100, 80)


@pytest.mark.usefixtures("decoder_path")
def test_output_blocks_hand_out_disjoint_lasting_slices(batch_of, same_events, monkeypatch):
    """Messages share output blocks: earlier batches stay intact as blocks fill up and larger ones are needed."""
    monkeypatch.setattr(backend, "ARENA_EVENTS", 100)
    rng = np.random.default_rng(3)
    decoders = {enc: ma.StreamDecoder(ma.EVENT_PACKET) for enc in ENCODINGS}
    decoders["dvs"] = ma.StreamDecoder(ma.DVS_EVENT_ARRAY)
    kept: list[tuple[EventBatch, EventBatch]] = []
    for i, n in enumerate([*rng.integers(0, 80, 30).tolist(), 250, 3, 1000, 0, 99]):
        for name, decoder in decoders.items():
            batch = encodable(batch_of(n, seed=i), name, start_ns=(1 + i) * 60_000_000)  # an evt3 stream goes on
            raw = ma.encode_event_array(batch) if name == "dvs" else ma.encode_event_packet(batch, name, seq=i)
            kept.append((decoder.decode(raw), batch))
    for got, want in kept:
        same_events(got, want)
    for (a, _), (b, _) in zip(kept, kept[5:], strict=False):
        assert not np.shares_memory(a.t, b.t)


@pytest.mark.usefixtures("decoder_path")
def test_a_full_block_is_reused_only_when_no_batch_holds_it(batch_of, same_events, monkeypatch):
    monkeypatch.setattr(backend, "ARENA_EVENTS", 100)
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    raws = [ma.encode_event_packet(batch_of(60, seed=s), "libcaer", seq=s) for s in range(4)]
    first = decoder.decode(raws[0])
    decoder.decode(raws[1])  # 120 > 100 events: a second block, while `first` holds the first
    assert not np.shares_memory(first.t, decoder.decode(raws[2]).t)
    same_events(first, batch_of(60, seed=0))
    if decoder._compiled:  # nothing holds the blocks any more: the next full block is rewound, not replaced
        del first
        arena = next(iter(decoder._decoders.values()))._arena
        block = weakref.ref(arena.block)  # a strong reference would itself keep the block from reuse
        for raw in raws:
            same_events(decoder.decode(raw), batch_of(60, seed=raws.index(raw)))
        assert arena.block is block()


def test_failed_packet_leaves_the_stream_state_unchanged(decoder_path, packet_of):
    """A packet that would move every evt3 state field but ends in an unknown code changes nothing."""
    decoder = ma.StreamDecoder(ma.EVENT_PACKET)
    clean = ma.StreamDecoder(ma.EVENT_PACKET)
    start = np.array([8 << 12 | 5, 6 << 12 | 7, 0 << 12 | 3, 3 << 12 | 1 << 11 | 20], "<u2").tobytes()
    for d in (decoder, clean):
        d.decode(packet_of("evt3", start))
    (state,) = (d.state.copy() for d in decoder._decoders.values())
    moving = [8 << 12 | 9, 6 << 12 | 1, 0 << 12 | 11, 3 << 12 | 30, 4 << 12 | 0xFFF, 2 << 12 | 4, 12 << 12]
    with pytest.raises(DecodeError, match="evt3: unsupported code 12 at word 6 of 7"):
        decoder.decode(packet_of("evt3", np.array(moving, "<u2").tobytes()))
    np.testing.assert_array_equal(next(iter(decoder._decoders.values())).state[: backend.OUT], state[: backend.OUT])
    after = np.array([4 << 12 | 0b101, 2 << 12 | 1 << 11 | 9], "<u2").tobytes()
    got, want = decoder.decode(packet_of("evt3", after)), clean.decode(packet_of("evt3", after))
    assert got.x.tolist() == want.x.tolist() == [20, 22, 9]
    assert got.y.tolist() == [3, 3, 3]
    assert got.p.tolist() == [1, 1, 1]


def test_new_batch_is_the_dataclass_batch(monkeypatch):
    """The decoders' constructor builds the same frozen EventBatch; it steps aside if EventBatch gets __post_init__."""
    a, b = np.arange(3, dtype=np.uint16), np.arange(3, dtype=np.int64)
    fields = (a, a[::-1], b, np.ones(3, np.int8), 7, 5, "cam", 11, 2)
    fast, slow = geometry.new_batch(*fields), EventBatch(*fields)
    assert geometry.new_batch is not EventBatch and type(fast) is EventBatch
    for name in (f.name for f in dataclasses.fields(EventBatch)):
        assert getattr(fast, name) is getattr(slow, name)
    assert repr(fast) == repr(slow)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.width = 8
    copied = pickle.loads(pickle.dumps(fast))
    assert (copied.x.tolist(), copied.frame_id, copied.dropped) == ([0, 1, 2], "cam", 2)
    assert dataclasses.replace(fast, width=9).width == 9
    monkeypatch.setattr(EventBatch, "__post_init__", lambda self: None, raising=False)
    assert types._event_batch_constructor() is EventBatch


def envelope_fields(envelope: tuple) -> tuple:
    """The envelope tuple without its buffer (compared by value across the two readers)."""
    *fields, _buf, start, n = envelope
    return (*fields, start, n)


def checked_or_error(reader, raw):
    try:
        return envelope_fields(reader(raw))
    except DecodeError:
        return None


@pytest.mark.parametrize("frame_id", ["", "c", "ca", "cam", "davis", "abcdefgh"])
@pytest.mark.parametrize("encoding", ENCODINGS)
def testfast_envelope_agrees_with_the_checked_reader(batch_of, frame_id, encoding):
    """For valid, truncated and corrupted messages the fast path gives the checked result or steps aside."""
    batch = encodable(batch_of(3, seed=2, frame_id=frame_id), encoding)
    raw = ma.encode_event_packet(batch, encoding, seq=9)
    want = envelope_fields(event_packet.checked_envelope(raw))
    assert (want[1], want[4], want[6]) == (frame_id, 9, encoding)
    if frame_id:  # an empty frame_id (no NUL) is legal but left to the checked reader
        assert envelope_fields(event_packet.fast_envelope(raw)) == want
    variants = [raw[:cut] for cut in range(len(raw))] + [raw + bytes(k) for k in (1, 7, 8)]
    variants += [raw[:i] + bytes([raw[i] ^ 0xFF]) + raw[i + 1 :] for i in range(len(raw) - 24)]
    for bad in variants:
        fast = event_packet.fast_envelope(bad)
        if fast is not None:
            assert envelope_fields(fast) == checked_or_error(event_packet.checked_envelope, bad)


@pytest.mark.parametrize("frame_id", ["", "c", "cam", "davis_left"])
def test_fast_dvs_header_agrees_with_the_checked_reader(batch_of, frame_id):
    def checked(raw: bytes) -> tuple | None:
        try:
            reader = CdrReader(raw, dvs.TYPE_NAME)
            stamp, fid = reader.header()
            height, width, n = reader.scalars("III", ("height", "width", "events count"))
            dvs._check_length(n, reader.remaining)
        except DecodeError:
            return None
        return stamp, fid, height, width, n, reader.pos

    raw = ma.encode_event_array(batch_of(4, seed=1, frame_id=frame_id))
    assert checked(raw) is not None
    if frame_id:
        assert dvs._fast_head(raw) == checked(raw)
    for bad in [raw[:cut] for cut in range(len(raw))] + [raw[:i] + b"\xff" + raw[i + 1 :] for i in range(len(raw))]:
        fast = dvs._fast_head(bad)
        if fast is not None:
            assert fast == checked(bad)


def test_big_endian_cdr_takes_the_checked_path(batch_of, same_events, typestore):
    """A CDR_BE envelope is not the fast path's case; it still decodes (through CdrReader)."""
    batch = batch_of(20, seed=4)
    raw = ma.encode_event_packet(batch, "libcaer_cmp")
    big = typestore.serialize_cdr(typestore.deserialize_cdr(raw, ma.EVENT_PACKET), ma.EVENT_PACKET, little_endian=False)
    assert event_packet.fast_envelope(big) is None
    same_events(ma.decode(ma.EVENT_PACKET, big), batch)


def test_lying_payload_length_in_thefast_envelope(packet_of):
    raw = bytearray(packet_of("mono", bytes(16)))
    struct.pack_into("<I", raw, len(raw) - 20, 8)  # says 8 bytes, 16 follow: 8 trailing bytes are too many
    assert event_packet.fast_envelope(bytes(raw)) is None
    with pytest.raises(DecodeError, match="8 bytes left after the 8-byte events"):
        ma.decode(ma.EVENT_PACKET, bytes(raw))


def test_cache_dir_follows_the_user_setting_and_writability(tmp_path):
    pkg = tmp_path / "pkg"
    home = {"HOME": str(tmp_path / "home")}
    assert backend.cache_dir_for(pkg, home, lambda p: True) is None  # in-tree cache is fine
    assert backend.cache_dir_for(pkg, home, lambda p: False) == tmp_path / "home/.cache/e2depth_ros/numba"
    xdg = {**home, "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    assert backend.cache_dir_for(pkg, xdg, lambda p: False) == tmp_path / "xdg/e2depth_ros/numba"
    user = {**xdg, "NUMBA_CACHE_DIR": str(tmp_path / "mine")}
    assert backend.cache_dir_for(pkg, user, lambda p: False) is None  # the user's choice stands
    checked: list[Path] = []
    backend.cache_dir_for(pkg, home, lambda p: checked.append(p) or True)
    assert checked == [pkg]
    assert (tmp_path / "home/.cache/e2depth_ros/numba").is_dir()  # the chosen directory exists


def test_cache_dir_falls_back_to_one_that_can_be_created(tmp_path):
    """An uncreatable user cache directory (a file in the way) gives a per-user temporary one; none at all, None."""
    blocker = tmp_path / "home" / ".cache"
    blocker.parent.mkdir()
    blocker.write_text("not a directory")
    env = {"HOME": str(tmp_path / "home"), "TMPDIR": str(tmp_path / "tmp")}
    got = backend.cache_dir_for(tmp_path / "pkg", env, lambda p: False)
    assert got is not None and got.is_relative_to(tmp_path / "tmp") and got.is_dir()
    assert not backend.usable(blocker / "e2depth_ros")
    assert backend.cache_dir_for(tmp_path / "pkg", env, lambda p: False, lambda p: False) is None
