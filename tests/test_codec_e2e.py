"""E2E on receive: bad CRC, wrong length, unknown ID, counter jumps and repeats are dropped and
counted, never raised; a fuzz over arbitrary frames keeps every frame accounted for."""
from hypothesis import given
from hypothesis import strategies as st

from hal.codec import Codec, Drop, E2EReceiver


def frames(n, name="MotorFeedback"):
    c = Codec()
    return [c.encode(name, {"EncoderAngle": 0.1 * k, "HubVelocity": 0.0, "DriverStatus": 1}) for k in range(n)]


def test_good_sequence_is_accepted():
    rx = E2EReceiver(Codec())
    assert all(isinstance(rx.decode(f, p), tuple) for f, p in frames(40))
    assert rx.stats.accepted == 40 and rx.stats.dropped_total == 0


def test_bad_crc_wrong_length_unknown_id_are_dropped_and_counted():
    rx = E2EReceiver(Codec())
    (fid, p), = frames(1)
    assert rx.decode(fid, bytes([p[0] ^ 0x5A]) + p[1:]) is Drop.BAD_CRC
    assert rx.decode(fid, p[:-1]) is Drop.WRONG_LENGTH
    assert rx.decode(fid, p + b"\x00") is Drop.WRONG_LENGTH
    assert rx.decode(0x7FF, p) is Drop.UNKNOWN_ID
    assert rx.decode(fid, p, is_extended=True) is Drop.UNKNOWN_ID
    d = rx.stats.dropped
    assert (d["bad_crc"], d["wrong_length"], d["unknown_id"]) == (1, 2, 2) and rx.stats.accepted == 0


def test_payload_bit_flip_is_caught_by_the_crc():
    rx = E2EReceiver(Codec())
    (fid, p), = frames(1)
    for byte in range(1, len(p)):
        for bit in range(8):
            bad = bytearray(p)
            bad[byte] ^= 1 << bit
            assert rx.decode(fid, bytes(bad)) is Drop.BAD_CRC


def test_counter_policy_repeat_loss_and_jump():
    rx = E2EReceiver(Codec())
    fs = frames(8)
    assert isinstance(rx.decode(*fs[0]), tuple)
    assert rx.decode(*fs[0]) is Drop.REPEATED
    assert isinstance(rx.decode(*fs[2]), tuple) and rx.stats.lost == 1  # delta 2 <= max delta 2
    assert rx.decode(*fs[6]) is Drop.COUNTER_JUMP  # delta 4: dropped, resynchronised on it
    assert isinstance(rx.decode(*fs[7]), tuple)


def test_messages_for_other_nodes_are_ignored_not_dropped():
    c = Codec()
    rx = E2EReceiver(c, c.messages_for("HUB_DRIVER"))
    fid, p = c.encode("FwStatus", {"FwState": 1})
    assert rx.decode(fid, p) is None and rx.stats.ignored == 1 and rx.stats.dropped_total == 0


@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.booleans(), st.binary(min_size=0, max_size=8)), max_size=80))
def test_fuzz_arbitrary_frames_never_raise_and_are_all_accounted(frames_in):
    rx = E2EReceiver(Codec())
    for fid, ext, data in frames_in:
        r = rx.decode(fid, data, ext)
        assert r is None or isinstance(r, (tuple, Drop))
    s = rx.stats
    assert s.received == len(frames_in) == s.accepted + s.ignored + s.dropped_total


@given(st.binary(min_size=2, max_size=8), st.integers(0, 255))
def test_table_crc_equals_cantools_autosar_profile2(payload, data_id):
    from cantools.autosar import compute_profile2_crc

    from hal.codec import profile2_crc
    assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)


def test_encoded_frames_pass_cantools_own_profile2_check():
    from cantools.autosar import check_profile2_crc
    c = Codec()
    for fid, p in frames(20):
        assert check_profile2_crc(p, c.by_id[fid].data_id)
