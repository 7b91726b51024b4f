"""The ingest bench measures real decoding: its driver-like streams decode back to the stream on both paths."""

from __future__ import annotations

import pytest

from e2depth_ros.bench import ingest
from e2depth_ros.types import EventBatch


@pytest.mark.parametrize("kind", sorted(ingest.TYPES))
def test_driver_stream_decodes_to_its_events(kind, decoder_path, same_events):
    messages, stream = ingest.driver_stream(kind, n_messages=6, seed=3)
    sizes = [len(b) for b in ingest.decode_all(ingest._decoder(kind, decoder_path == "compiled"), messages)]
    assert len(messages) == 6 and all(ingest.DRIVER_SIZES[0] <= n <= ingest.DRIVER_SIZES[1] for n in sizes)
    decoder = ingest._decoder(kind, decoder_path == "compiled")
    for _ in range(2):  # a second pass after reset() decodes the same events (evt3 state restarts)
        same_events(EventBatch.concat(ingest.decode_all(decoder, messages)), stream)
