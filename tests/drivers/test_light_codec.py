"""drivers.light.codec: literal lines, round trips and fuzzing (PROTOCOL.md)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.light import codec
from drivers.light.codec import Reply


def test_literal_request_and_checksum():
    line = codec.encode_request(7, "SI", 3, "55.0")
    body = b"7 SI 3 55.0"
    assert line == body + b"*" + f"{codec.checksum(body):02X}".encode() + b"\r\n"
    req = codec.decode_request(line[:-2])
    assert (req.seq, req.command, req.args) == (7, "SI", ("3", "55.0"))


def test_literal_replies():
    ok = codec.encode_reply(Reply(12, True, ("00004",)))
    assert codec.decode_reply(ok.rstrip(b"\r\n")) == Reply(12, True, ("00004",))
    er = codec.encode_reply(Reply(3, False, code=20, text="channel 5 open circuit"))
    got = codec.decode_reply(er.rstrip(b"\r\n"))
    assert (got.ok, got.code, got.text) == (False, 20, "channel 5 open circuit")


@pytest.mark.parametrize(
    ("line", "match"),
    [
        (b"1 ID", "checksum"),
        (b"1 ID*ZZ", "not hex"),
        (b"1 ID*00", "mismatch"),
        (b"\xff\xfe*00", "non-printable"),
        (b"x" * 200, "exceeds"),
    ],
)
def test_malformed_lines_raise_protocol_error(line, match):
    with pytest.raises(ProtocolError, match=match):
        codec.decode_reply(line)


def test_encoder_refuses_bad_requests():
    with pytest.raises(ValueError, match="unknown command"):
        codec.encode_request(1, "XX")
    with pytest.raises(ValueError, match="argument"):
        codec.encode_request(1, "SI", 1)
    with pytest.raises(ValueError, match="seq"):
        codec.encode_request(10000, "ID")
    with pytest.raises(ValueError, match="spaces"):
        codec.encode_request(1, "EN", "1 2")


def test_masks():
    assert codec.format_mask([1, 20], 20) == "80001"
    assert codec.parse_mask("80001", 20) == {1, 20}
    with pytest.raises(ValueError, match="outside"):
        codec.format_mask([21], 20)
    with pytest.raises(ProtocolError, match="channel 21"):
        codec.parse_mask("100000", 20)
    with pytest.raises(ProtocolError, match="hexadecimal"):
        codec.parse_mask("12G", 20)


def test_line_decoder_splits_resyncs_and_bounds():
    d = codec.LineDecoder(bytes)
    assert d.feed(b"1 OK*") == []
    assert d.feed(b"00\r\n2 OK*01\n") == [b"1 OK*00", b"2 OK*01"]
    with pytest.raises(ProtocolError, match="longer") as info:
        d.feed(b"4 OK*03\n" + b"y" * (codec.MAX_LINE + 10))
    assert info.value.frames == [b"4 OK*03"]  # the good line before it is kept
    # rest of the over-long line is skipped silently
    assert d.feed(b"yyyy\r\n3 OK*02\r\n") == [b"3 OK*02"]


def test_reply_decoder_reports_a_damaged_line_and_carries_on():
    d = codec.LineDecoder(codec.decode_reply)
    good = codec.encode_reply(Reply(5, True, ("1",)))
    bad = bytearray(codec.encode_reply(Reply(6, True, ("2",))))
    bad[0] ^= 0x01
    with pytest.raises(ProtocolError, match="checksum") as info:
        d.feed(good + bytes(bad) + codec.encode_reply(Reply(7, True)))
    assert info.value.frames == [Reply(5, True, ("1",))]
    assert d.feed(b"") == [Reply(7, True)]


_tokens = st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E,
                                         blacklist_characters="*"), min_size=1, max_size=8)


@given(seq=st.integers(0, codec.MAX_SEQ), fields=st.lists(_tokens, max_size=5))
def test_ok_reply_round_trip(seq, fields):
    reply = Reply(seq, True, tuple(fields))
    assert codec.decode_reply(codec.encode_reply(reply)[:-2]) == reply


@given(seq=st.integers(0, codec.MAX_SEQ), code=st.integers(0, 999), text=st.text(max_size=80))
def test_error_reply_round_trip_keeps_code(seq, code, text):
    got = codec.decode_reply(codec.encode_reply(Reply(seq, False, code=code, text=text))[:-2])
    assert got.seq == seq and got.code == code and not got.ok


@settings(max_examples=300)
@given(data=st.binary(max_size=400))
def test_fuzzed_bytes_only_ever_raise_protocol_error(data):
    d = codec.LineDecoder(bytes)
    lines: list[bytes] = []
    chunk = data
    for _ in range(500):
        try:
            lines += d.feed(chunk)
        except ProtocolError as exc:
            lines += exc.frames
            chunk = b""
            continue
        break
    for line in lines:
        for decode in (codec.decode_reply, codec.decode_request):
            try:
                decode(line)
            except ProtocolError:
                pass


@settings(max_examples=200)
@given(seq=st.integers(0, codec.MAX_SEQ), pos=st.integers(0, 200), flip=st.integers(1, 127))
def test_any_single_byte_flip_is_detected(seq, pos, flip):
    line = codec.encode_reply(Reply(seq, True, ("80001",)))[:-2]
    buf = bytearray(line)
    buf[pos % len(buf)] ^= flip
    try:
        got = codec.decode_reply(bytes(buf))
    except ProtocolError:
        return
    # XOR checksums catch every single-byte change
    raise AssertionError(f"flip went unnoticed: {bytes(buf)!r} -> {got}")
