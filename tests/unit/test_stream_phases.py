"""Telemetry streams are spread over the frames (autopilot/gcs_link.py stream_phase_us): no frame
builds and sends every stream at once, and each stream keeps its rate."""

from __future__ import annotations

import socket
from collections import Counter

from autopilot import streams
from autopilot.gcs_link import GcsLink, next_on_grid, stream_phase_us
from autopilot.params import ParamStore
from tests.unit.test_gcs_link import STEP_US, FakeHandler, make_snapshot


def test_next_on_grid_is_the_first_grid_point_after_now() -> None:
    assert next_on_grid(0, 200_000, 12_000) == 12_000
    assert next_on_grid(12_000, 200_000, 12_000) == 212_000
    assert next_on_grid(13_000, 200_000, 12_000) == 212_000
    assert next_on_grid(411_999, 200_000, 12_000) == 412_000
    for t in range(0, 1_000_000, 7_919):
        n = next_on_grid(t, 100_000, 36_000)
        assert t < n <= t + 100_000 and (n - 36_000) % 100_000 == 0


def test_phases_are_whole_frames_and_the_links_differ() -> None:
    for mid, sdef in streams.STREAMS.items():
        iv = sdef.default_interval_us
        if iv <= 0:
            continue
        for link in (0, 1):
            ph = stream_phase_us(mid, iv, link)
            assert 0 <= ph < iv
            if iv % STEP_US == 0:
                assert ph % STEP_US == 0
    gps = streams.mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT
    assert stream_phase_us(gps, 200_000, 0) != stream_phase_us(gps, 200_000, 1)


def _per_frame(link_id: int, seconds: float) -> tuple[list[int], list[Counter[int]]]:
    """Messages the link sends to its remote per frame, and per frame which message ids."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    sent: list[bytes] = []
    link = GcsLink(
        ParamStore(),
        FakeHandler(),
        remote=rx.getsockname(),
        bind=("127.0.0.1", 0),
        tap=sent.append,
        link_id=link_id,
    )
    counts: list[int] = []
    ids: list[Counter[int]] = []
    try:
        for k in range(round(seconds * 1e6 / STEP_US)):
            t = k * STEP_US
            n0 = len(sent)
            link.service(make_snapshot(t), t)
            new = sent[n0:]
            counts.append(len(new))
            ids.append(Counter(raw[7] | raw[8] << 8 | raw[9] << 16 for raw in new))
    finally:
        link.close()
        rx.close()
    return counts, ids


def test_no_frame_sends_the_streams_all_at_once_and_every_rate_is_kept() -> None:
    both: list[int] = []
    for link_id in (0, 1):
        counts, ids = _per_frame(link_id, 3.0)
        both = [a + b for a, b in zip(both, counts, strict=True)] if both else counts
        steady = counts[250:]  # after the first second (a new client gets every stream at once)
        # the default streams are ~210 messages a second per link: before the phases were
        # spread, the frame where the 1, 2, 5 and 10 Hz streams fell together sent 22
        assert max(steady) <= 8, max(steady)
        per_s: Counter[int] = Counter()
        for c in ids[250:500]:
            per_s.update(c)
        for mid, sdef in streams.STREAMS.items():
            iv = sdef.default_interval_us
            if iv <= 0 or mid not in per_s:
                continue
            per_msg = max(1, max(c[mid] for c in ids[250:] if c[mid]))  # messages per send (ESC: per 4 rotors)
            sends = per_s[mid] / per_msg
            expected = 1e6 / iv
            assert abs(sends - expected) <= 1.0, (mid, sends, expected)
    # both links: 44 messages in one frame before; and few frames send anything (each builds
    # the snapshot): about 90 of the 250 a second
    assert max(both[250:]) <= 12, max(both[250:])
    assert sum(1 for c in both[250:500] if c) <= 100
