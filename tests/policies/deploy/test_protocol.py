"""Wire format: round trips, docs/protocol.md's vectors and tables, and a fuzzed streaming decoder."""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from policies.deploy import protocol as p

DOC = Path(__file__).resolve().parents[3] / "docs" / "protocol.md"
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --- samples ------------------------------------------------------------------------------------
def _segment_cmd(mode: p.StartMode = p.StartMode.IMMEDIATE) -> p.SegmentCmd:
    return p.SegmentCmd(start_mode=mode, q1=[0, 0.38, 0, 0.75, -0.75, 0.5])


def samples() -> list[p.Message]:
    six = np.linspace(-1.0, 1.0, 6)
    return [
        p.Handshake(),
        p.HandshakeAck(ack_seq=7, firmware=0x00010203),
        p.Config(v_max=[0.5] * 6, a_max=[0.3] * 6, q_min=-np.pi * np.ones(6), q_max=np.pi * np.ones(6)),
        _segment_cmd(p.StartMode.QUEUED),
        p.Stop(),
        p.EStop(),
        p.Clear(),
        p.Heartbeat(host_time_ms=123456),
        p.Telemetry(
            tick=99,
            last_applied_seq=4,
            queue_depth=2,
            fault_bits=int(p.Fault.WATCHDOG | p.Fault.MOTOR),
            state=p.McuState.MOVING,
            q=six,
            qd=six * 0.1,
            tau=six * 10,
        ),
        p.Ack(ack_seq=3, ack_type=p.MsgType.CONFIG),
        p.Nack(ack_seq=9, ack_type=p.MsgType.SEGMENT, reason=p.NackReason.STALE_SEQ),
    ]


VECTORS = {
    "heartbeat": (p.Heartbeat(host_time_ms=1000), 1),
    "handshake": (p.Handshake(), 2),
    "ack": (p.Ack(ack_seq=3, ack_type=p.MsgType.CONFIG), 256),
    "segment": (_segment_cmd(), 4),
}


# --- round trips --------------------------------------------------------------------------------
def test_samples_cover_every_type() -> None:
    assert {m.TYPE for m in samples()} == set(p.MESSAGE_CLASSES)


@pytest.mark.parametrize("msg", samples(), ids=lambda m: type(m).__name__)
def test_round_trip_every_type(msg: p.Message) -> None:
    frame = p.encode(msg, 4242)
    assert frame.endswith(b"\x00") and frame.count(0) == 1
    assert p.decode_frame(frame) == (4242, msg)
    dec = p.Decoder()
    assert dec.feed(frame) == [p.Frame(4242, msg)]
    assert dec.stats["frames"] == 1 and dec.errors == 0


def test_messages_hold_float32_values() -> None:
    msg = p.Heartbeat(5)
    hs = p.Handshake(tick=0.001)
    assert hs.tick == float(np.float32(0.001)) and msg.host_time_ms == 5
    cfg = p.Config([0.1] * 6, [0.2] * 6, [-1] * 6, [1] * 6)
    assert all(v == float(np.float32(0.1)) for v in cfg.v_max)
    assert hash(cfg) == hash(p.decode_frame(p.encode(cfg, 1)).msg)


def test_encoded_sizes_match_doc_budget() -> None:
    sizes = {type(m).__name__: len(p.encode(m, 1)) for m in samples()}
    assert sizes["Heartbeat"] == 18 and sizes["SegmentCmd"] == 42 and sizes["Telemetry"] == 98
    # survive 1 % per-byte corruption about 2/3 and 1/3 of the time (0.99^42, 0.99^98)
    assert 0.99 ** sizes["SegmentCmd"] > 0.65 and 0.99 ** sizes["Telemetry"] > 0.37


def test_telemetry_power_is_tau_times_qd() -> None:
    tel = samples()[8]
    assert isinstance(tel, p.Telemetry)
    np.testing.assert_allclose(tel.power, np.asarray(tel.tau) * np.asarray(tel.qd), rtol=1e-6)


def test_segment_target_round_trips_in_float32() -> None:
    from envs.robot import params

    cmd = p.SegmentCmd.to(params.Q_PICK)
    back = p.decode_frame(p.encode(cmd, 11)).msg
    assert back == cmd and back.start_mode == p.StartMode.IMMEDIATE
    np.testing.assert_allclose(back.q1, params.Q_PICK, rtol=1e-7, atol=1e-7)
    assert np.float32(back.q1[3]) == np.float32(params.Q_PICK[3])


def test_handshake_periods_are_bounded() -> None:
    for name in ("heartbeat_period", "telemetry_period"):
        with pytest.raises(ValueError, match=name):
            p.encode(p.Handshake(**{name: 1.5}), 1)
        assert p.decode_frame(p.encode(p.Handshake(**{name: 1.0}), 1)).msg == p.Handshake(**{name: 1.0})


# --- encoding errors ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("msg", "match"),
    [
        (p.Config([1] * 6, [1] * 5, [-1] * 6, [1] * 6), "a_max: wrong joint count 5"),
        (p.Config([1] * 6, [1] * 6, [-1] * 6, [1, 1, 1, np.nan, 1, 1]), r"q_max\[3\] = nan"),
        (p.Config([1] * 6, [1] * 6, [-1] * 6, [1, 1, 1, 1e39, 1, 1]), r"q_max\[3\] = inf"),
        (p.Config([1] * 6, [1] * 6, [2] * 6, [1] * 6), r"q_min\[0\]"),
        (p.Config([], [], [], []), "joint count 0"),
        (p.Handshake(tick=float("nan")), "tick = nan"),
        (p.Handshake(n_joints=0), "n_joints = 0"),
        (p.Heartbeat(host_time_ms=-1), "host_time_ms = -1"),
        (p.Ack(ack_seq=70000, ack_type=p.MsgType.STOP), "ack_seq = 70000"),
        (p.Nack(ack_seq=1, ack_type=p.MsgType.STOP, reason=200), "reason = 200"),
    ],
)
def test_encode_rejects_invalid_messages(msg: p.Message, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        p.encode(msg, 1)


def test_encode_rejects_bad_segment_and_seq() -> None:
    cmd = _segment_cmd()
    with pytest.raises(ValueError, match=r"q1\[2\] = nan"):
        p.encode(p.SegmentCmd(p.StartMode.IMMEDIATE, [0, 0, math.nan, 0, 0, 0]), 1)
    with pytest.raises(ValueError, match="joint count 17"):
        p.encode(p.SegmentCmd(p.StartMode.IMMEDIATE, [0.0] * 17), 1)
    with pytest.raises(ValueError, match="start_mode = 5"):
        p.encode(p.SegmentCmd(5, cmd.q1), 1)
    with pytest.raises(ValueError, match="seq = 65536"):
        p.encode(cmd, 65536)


# --- decoder error accounting -------------------------------------------------------------------
def _frame_from_body(body: bytes, crc: int | None = None) -> bytes:
    crc = p.crc32_mpeg2(body) if crc is None else crc
    return cobs.encode(body + struct.pack("<I", crc)) + b"\x00"


def _body(
    mtype: int, payload: bytes, version: int = p.PROTOCOL_VERSION, length: int | None = None, reserved: int = 0
) -> bytes:
    length = len(payload) if length is None else length
    return p.HEADER.pack(version, mtype, 1, length, reserved) + payload


def _bad_frames() -> dict[str, bytes]:
    good = p.encode(p.Heartbeat(1), 1)
    raw = cobs.decode(good[:-1])
    nan_cfg = struct.pack("<BBH", 1, 0, 0) + struct.pack("<4f", 1.0, 1.0, -1.0, float("nan"))
    return {
        "cobs_error": b"\x05\x01\x02\x00",
        "too_short": _frame_from_body(b"\x01\x20\x01"),
        "crc_error": cobs.encode(raw[:-1] + bytes([raw[-1] ^ 0x01])) + b"\x00",
        "bad_version": _frame_from_body(_body(0x20, b"\x00" * 4, version=1)),
        "bad_header": _frame_from_body(_body(0x20, b"\x00" * 4, reserved=1)),
        "unknown_type": _frame_from_body(_body(0x7F, b"\x00" * 4)),
        "bad_length": _frame_from_body(_body(0x20, b"\x00" * 4, length=8)),
        "bad_value": _frame_from_body(_body(0x03, nan_cfg)),
        "overflow": b"\x01" * (p.MAX_ENCODED + 10) + b"\x00",
    }


@pytest.mark.parametrize("kind", list(_bad_frames()))
def test_decoder_counts_each_kind_of_error(kind: str) -> None:
    dec = p.Decoder()
    good = p.encode(p.Stop(), 5)
    assert dec.feed(good + _bad_frames()[kind] + good) == [p.Frame(5, p.Stop())] * 2
    assert dec.stats[kind] == 1
    assert dec.errors == 1
    if kind != "overflow":  # a single-frame decode has no buffer limit
        with pytest.raises(ValueError, match=kind):
            p.decode_frame(_bad_frames()[kind])


def test_decoder_rejects_wrong_payload_sizes_for_joint_count() -> None:
    cfg = p.Config([1] * 3, [1] * 3, [-1] * 3, [1] * 3).pack()
    dec = p.Decoder()
    dec.feed(_frame_from_body(_body(0x03, cfg[:-4])))  # one float short for n = 3
    dec.feed(_frame_from_body(_body(0x03, b"\x00" + cfg[1:])))  # n = 0
    dec.feed(_frame_from_body(_body(0x03, b"\x11" + cfg[1:])))  # n = 17
    assert dec.stats["bad_length"] == 1 and dec.stats["bad_value"] == 2


# --- CRC ------------------------------------------------------------------------------------------
def _crc_bitwise(data: bytes) -> int:
    """Textbook MSB-first CRC-32/MPEG-2, independent of the crc package."""
    reg = 0xFFFFFFFF
    for byte in data:
        reg ^= byte << 24
        for _ in range(8):
            reg = ((reg << 1) ^ 0x04C11DB7) if reg & 0x80000000 else reg << 1
            reg &= 0xFFFFFFFF
    return reg


def _crc_stm32f4(words: list[int]) -> int:
    """The F4 CRC unit: DR = 0xFFFFFFFF after reset, each 32-bit write shifted in from bit 31."""
    reg = 0xFFFFFFFF
    for w in words:
        reg ^= w
        for _ in range(32):
            reg = ((reg << 1) ^ 0x04C11DB7) if reg & 0x80000000 else reg << 1
            reg &= 0xFFFFFFFF
    return reg


def _rev(w: int) -> int:
    return int.from_bytes(w.to_bytes(4, "little"), "big")


def test_crc_check_values_from_doc() -> None:
    checks = re.findall(r'check: crc32_mpeg2\("([^"]*)"\) = (0x[0-9A-Fa-f]{8})', DOC.read_text())
    assert ("123456789", "0x0376E6E7") in checks and len(checks) >= 3
    for text, value in checks:
        assert p.crc32_mpeg2(text.encode()) == int(value, 16) == _crc_bitwise(text.encode())


@given(st.binary(max_size=64).map(lambda b: b + b"\x00" * (-len(b) % 4)))
@settings(max_examples=60, deadline=None)
def test_stm32_word_feeding_with_rev_equals_byte_crc(body: bytes) -> None:
    # docs/protocol.md: memcpy a little-endian word, then __REV, then write it to CRC->DR
    words = [_rev(int.from_bytes(body[i : i + 4], "little")) for i in range(0, len(body), 4)]
    assert _crc_stm32f4(words) == p.crc32_mpeg2(body) == _crc_bitwise(body)


# --- docs/protocol.md: vectors and tables ---------------------------------------------------------
def _doc_vectors() -> dict[str, dict[str, str]]:
    blocks = re.findall(r"```text\n(vector:.*?)```", DOC.read_text(), flags=re.S)
    out: dict[str, dict[str, str]] = {}
    for block in blocks:
        fields: dict[str, str] = {}
        key = ""
        for line in block.splitlines():
            m = re.match(r"(\w+):\s+(.*)", line)
            if m:
                key, fields[m[1]] = m[1], m[2].strip()
            elif line.strip():
                fields[key] += " " + line.strip()
        out[fields["vector"]] = fields
    return out


def test_doc_has_vectors_for_the_named_messages() -> None:
    assert set(_doc_vectors()) == set(VECTORS) and len(VECTORS) >= 3


@pytest.mark.parametrize("name", list(VECTORS))
def test_doc_vectors(name: str) -> None:
    fields = _doc_vectors()[name]
    msg, seq = VECTORS[name]
    body, frame = bytes.fromhex(fields["body"]), bytes.fromhex(fields["frame"])
    assert int(fields["seq"]) == seq
    assert p.crc32_mpeg2(body) == int(fields["crc"], 16) == _crc_bitwise(body)
    assert cobs.decode(frame[:-1]) == body + struct.pack("<I", int(fields["crc"], 16))
    assert p.encode(msg, seq) == frame
    assert p.decode_frame(frame) == (seq, msg)


def test_doc_message_table_matches_code() -> None:
    rows = re.findall(r"^\| (0x[0-9a-f]{2}) \| (\w+) \| [^|]+ \| ([^|]+) \|", DOC.read_text(), re.M)
    table = {name: (int(code, 16), size.strip()) for code, name, size in rows}
    assert {name: code for name, (code, _) in table.items()} == {t.name: int(t) for t in p.MsgType}
    for msg in samples():
        n = msg.joint_count
        assert eval(table[msg.TYPE.name][1].replace(" n", "*n"), {"n": n}) == len(msg.pack())


def test_doc_reason_and_fault_tables_match_code() -> None:
    text = DOC.read_text()
    reasons = dict(re.findall(r"^\| (\d+) \| ([A-Z_]+) \| [^|]+ \|$", text, re.M))
    assert {int(k): v for k, v in reasons.items()} == {int(r): r.name for r in p.NackReason}
    faults = re.findall(r"^\| (\d) \| ([A-Z_]+) \| [^|]+ \| [^|]+ \|$", text, re.M)
    assert {1 << int(b): name for b, name in faults} == {int(f): f.name for f in p.Fault}


def test_doc_timing_constants_match_code() -> None:
    text = DOC.read_text()
    assert "heartbeat period | 50 ms" in text and p.HEARTBEAT_PERIOD == 0.05
    assert "3 heartbeat periods (150 ms)" in text and p.WATCHDOG_MISSES == 3
    assert "telemetry period | 20 ms" in text and p.TELEMETRY_PERIOD == 0.02
    assert "250 ms since the newest TELEMETRY" in text and p.STALE_AFTER == 0.25
    assert "200 ms per try, 5 tries" in text and (p.ACK_TIMEOUT, p.ACK_RETRIES) == (0.2, 5)


def test_default_tick_is_the_models_tick() -> None:
    from envs.robot import params

    assert p.DEFAULT_TICK == params.CONTROL_TICK


# --- fuzz -----------------------------------------------------------------------------------------
F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
POS32 = st.floats(min_value=2.0**-10, max_value=1024.0, width=32)
U16 = st.integers(0, 0xFFFF)


@st.composite
def messages(draw: st.DrawFn) -> p.Message:
    n = draw(st.integers(1, 6))
    arr = st.lists(F32, min_size=n, max_size=n)
    kind = draw(st.sampled_from(sorted(p.MESSAGE_CLASSES)))
    cls = p.MESSAGE_CLASSES[kind]
    if cls is p.Handshake:
        period = st.floats(0.0009765625, 1.0, width=32)
        return p.Handshake(draw(st.integers(0, 255)), n, draw(POS32), draw(period), draw(period))
    if cls is p.HandshakeAck:
        return p.HandshakeAck(draw(U16), draw(st.integers(0, 255)), n, draw(POS32), draw(st.integers(0, 2**32 - 1)))
    if cls is p.Config:
        lo, hi = np.sort([draw(arr), draw(arr)], axis=0)
        return p.Config(
            draw(st.lists(POS32, min_size=n, max_size=n)), draw(st.lists(POS32, min_size=n, max_size=n)), lo, hi
        )
    if cls is p.SegmentCmd:
        return p.SegmentCmd(draw(st.sampled_from(list(p.StartMode))), draw(arr))
    if cls is p.Heartbeat:
        return p.Heartbeat(draw(st.integers(0, 2**32 - 1)))
    if cls is p.Telemetry:
        return p.Telemetry(draw(st.integers(0, 2**32 - 1)), draw(U16), draw(st.integers(0, 255)), draw(U16),
                           draw(st.sampled_from(list(p.McuState))), draw(arr), draw(arr), draw(arr))  # fmt: skip
    if cls is p.Ack:
        return p.Ack(draw(U16), draw(st.sampled_from(list(p.MsgType))))
    if cls is p.Nack:
        return p.Nack(draw(U16), draw(st.sampled_from(list(p.MsgType))), draw(st.sampled_from(list(p.NackReason))))
    return cls()


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def _feed(dec: p.Decoder, data: bytes, cuts: list[int]) -> list[p.Frame]:
    out: list[p.Frame] = []
    for chunk in _chunks(data, cuts):
        out += dec.feed(chunk)
    return out


@given(st.lists(st.tuples(messages(), U16), min_size=1, max_size=6), st.lists(st.integers(0, 10_000), max_size=8))
@FUZZ
def test_fuzz_clean_stream_in_any_chunking_decodes_exactly(sent: list[tuple[p.Message, int]], cuts: list[int]) -> None:
    data = b"".join(p.encode(m, s) for m, s in sent)
    dec = p.Decoder()
    assert _feed(dec, data, cuts) == [p.Frame(s, m) for m, s in sent]
    assert dec.errors == 0


@given(st.binary(max_size=3000), st.lists(st.integers(0, 10_000), max_size=8))
@FUZZ
def test_fuzz_random_bytes_never_raise(data: bytes, cuts: list[int]) -> None:
    dec = p.Decoder()
    _feed(dec, data, cuts)
    _feed(dec, p.encode(p.Stop(), 1), [])
    assert dec.stats["internal_error"] == 0
    assert p.Frame(1, p.Stop()) in _feed(dec, b"\x00" + p.encode(p.Stop(), 1), [])


@st.composite
def damaged_streams(draw: st.DrawFn) -> tuple[list[p.Frame], bytes]:
    sent = [p.Frame(s, m) for m, s in draw(st.lists(st.tuples(messages(), U16), min_size=1, max_size=6))]
    frames = [p.encode(f.msg, f.seq) for f in sent]
    ops = draw(st.lists(st.sampled_from(["truncate", "flip", "duplicate", "swap", "garbage", "drop"]), max_size=6))
    for op in ops:
        i = draw(st.integers(0, len(frames) - 1)) if frames else 0
        if not frames:
            break
        if op == "truncate":
            frames[i] = frames[i][: draw(st.integers(0, len(frames[i]) - 1))] + b"\x00"
        elif op == "flip":
            b = bytearray(frames[i])
            for _ in range(draw(st.integers(1, 4))):
                b[draw(st.integers(0, len(b) - 1))] ^= 1 << draw(st.integers(0, 7))
            frames[i] = bytes(b)
        elif op == "duplicate":
            frames.insert(i, frames[i])
        elif op == "swap":
            j = draw(st.integers(0, len(frames) - 1))
            frames[i], frames[j] = frames[j], frames[i]
        elif op == "garbage":
            frames.insert(i, draw(st.binary(min_size=1, max_size=40)))
        else:
            frames.pop(i)
    return sent, b"".join(frames)


@given(damaged_streams(), st.lists(st.integers(0, 10_000), max_size=8))
@FUZZ
def test_fuzz_damaged_streams_only_decode_sent_frames(stream: tuple[list[p.Frame], bytes], cuts: list[int]) -> None:
    sent, data = stream
    dec = p.Decoder()
    got = _feed(dec, data, cuts)
    assert all(frame in sent for frame in got)
    assert dec.stats["internal_error"] == 0
    # the decoder resynchronises: a good frame after the damage always comes through
    assert _feed(dec, b"\x00" + p.encode(p.Clear(), 77), []) == [p.Frame(77, p.Clear())]


# --- sequence numbers -----------------------------------------------------------------------------
def _wire(t: int) -> int:
    """The host's seq after t increments from 0: seq_next cycles 1..65535, skipping 0."""
    return t % 0xFFFF + 1


@given(st.integers(0, 10**7))
def test_seq_next_wraps_and_skips_zero(t: int) -> None:
    assert p.seq_next(_wire(t)) == _wire(t + 1)
    assert p.seq_next(0xFFFF) == 1 and p.seq_next(0) == 1


@given(st.integers(0, 10**7), st.integers(1, 32000))
def test_seq_newer_across_wrap(t: int, gap: int) -> None:
    a, b = _wire(t + gap), _wire(t)
    assert p.seq_newer(a, b) and not p.seq_newer(b, a)
    assert not p.seq_newer(a, a)


@given(
    st.integers(0, 10**6),
    st.lists(st.integers(1, 50), min_size=1, max_size=60),
    st.lists(st.tuples(st.integers(0, 59), st.integers(-3, 3)), max_size=20),
    st.lists(st.integers(0, 59), max_size=10),
)
def test_newest_wins_applies_only_newer_segments(
    start: int, gaps: list[int], moves: list[tuple[int, int]], dups: list[int]
) -> None:
    true = list(np.cumsum(gaps) + start)
    order = list(true)
    for i, d in moves:  # reorder a little on the way
        i %= len(order)
        j = min(max(i + d, 0), len(order) - 1)
        order[i], order[j] = order[j], order[i]
    for i in dups:  # and duplicate some
        order.insert(i % len(order), order[i % len(order)])
    rule, newest, applied = p.NewestWins(), -1, []
    for t in order:
        expect = t > newest
        assert rule.accept(_wire(int(t))) == expect
        if expect:
            newest = t
            applied.append(t)
    assert applied == sorted(set(applied)) and applied[-1] == max(true)
    rule.reset()
    assert rule.accept(_wire(start))
