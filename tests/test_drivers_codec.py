"""The precompiled codec against cantools, on random payloads of every message."""

from __future__ import annotations

import math
import random

import cantools
import pytest

from drivers.codec import Codec, CodecError

SYNTHETIC_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 MIXED: 8 A
 SG_ BigSigned : 7|12@0- (0.5,-3) [-1027|1020.5] "x" B
 SG_ BigUnsigned : 19|7@0+ (1,0) [0|127] "" B
 SG_ LittleOff : 32|10@1+ (0.25,100) [100|355.75] "y" B
 SG_ LittleNarrow : 44|8@1- (1,0) [-50|50] "" B
 SG_ Tail : 63|4@0+ (1,0) [0|15] "" B
BO_ 101 SHORT: 3 A
 SG_ S1 : 0|5@1+ (1,0) [0|31] "" B
 SG_ S2 : 5|13@1- (0.001,0) [-4.096|4.095] "" B
 SG_ S3 : 23|6@0+ (2,1) [1|127] "" B
"""


def _assert_same(ours: dict, theirs: dict) -> None:
    assert ours.keys() == theirs.keys()
    for name, value in theirs.items():
        assert math.isclose(ours[name], value, rel_tol=1e-12, abs_tol=1e-12), name


@pytest.fixture(scope="module")
def synthetic_db():
    return cantools.database.load_string(SYNTHETIC_DBC, database_format="dbc", strict=True)


@pytest.mark.parametrize("which", ["rig", "synthetic"])
def test_decode_matches_cantools_on_random_payloads(which, db, synthetic_db):
    database = db if which == "rig" else synthetic_db
    codec = Codec(database)
    rng = random.Random(1234)
    for message in database.messages:
        mc = codec.message(message.name)
        for _ in range(2000):
            data = bytes(rng.getrandbits(8) for _ in range(message.length))
            theirs = database.decode_message(message.frame_id, data, decode_choices=False,
                                             scaling=True)
            _assert_same(mc.decode(data), theirs)


def test_range_flag_marks_values_outside_the_dbc_range(db, synthetic_db):
    codec = Codec(synthetic_db)
    mc = codec.message("MIXED")
    decode = mc.decoder(["LittleNarrow"])
    rng = random.Random(5)
    seen = {True: 0, False: 0}
    for _ in range(3000):
        data = bytes(rng.getrandbits(8) for _ in range(8))
        value, flag = decode(data)
        assert flag == (not -50 <= value <= 50)
        seen[flag] += 1
    assert seen[True] and seen[False]
    # the rig's MOTOR_CMD speed is narrower than its 16 bits (+-1500 of +-1638.4 rpm)
    cmd = Codec(db).message("MOTOR_CMD")
    _, flag = cmd.decoder(["MotorCmd_TargetSpeed"])(
        (31000).to_bytes(2, "little", signed=True) + bytes(6))
    assert flag is True


def test_chosen_order_and_integers(db):
    mc = Codec(db).message("ENC_TOP")
    data = db.encode_message("ENC_TOP", {"EncTop_Count": 65535, "EncTop_Speed": -1.2345,
                                         "EncTop_Status": 3, "EncTop_Counter": 200})
    counter, count, speed, flag = mc.decoder(["EncTop_Counter", "EncTop_Count",
                                              "EncTop_Speed"])(data)
    assert (counter, count, flag) == (200, 65535, False)
    assert isinstance(counter, int) and isinstance(count, int)
    assert speed == pytest.approx(-1.2345, abs=1e-12)
    (only,) = mc.decoder(["EncTop_Status"], range_flag=False)(data)
    assert only == 3


@pytest.mark.parametrize("which", ["rig", "synthetic"])
def test_encode_matches_cantools(which, db, synthetic_db):
    database = db if which == "rig" else synthetic_db
    codec = Codec(database)
    rng = random.Random(99)
    for message in database.messages:
        mc = codec.message(message.name)
        for _ in range(300):
            data = bytes(rng.getrandbits(8) for _ in range(message.length))
            values = database.decode_message(message.frame_id, data, decode_choices=False)
            if any(not (s.minimum <= values[s.name] <= s.maximum) for s in message.signals):
                continue  # cantools refuses those with strict; ours too (tested below)
            assert mc.encode(values) == database.encode_message(message.frame_id, values)
            _assert_same(mc.decode(mc.encode(values)), values)  # unused bits are 0


def test_encode_refuses_out_of_range(db):
    mc = Codec(db).message("MOTOR_CMD")
    with pytest.raises(CodecError, match="MotorCmd_TargetSpeed"):
        mc.encode({"MotorCmd_TargetSpeed": 1600.0})
    with pytest.raises(CodecError):
        mc.encode({"MotorCmd_Heartbeat": 256})


def test_unsupported_messages_are_rejected():
    float_dbc = SYNTHETIC_DBC.replace("BO_ 101 SHORT: 3 A", "BO_ 101 SHORT: 3 A") + (
        "BO_ 102 FLOATY: 4 A\n SG_ F : 0|32@1- (1,0) [0|0] \"\" B\n"
        "SIG_VALTYPE_ 102 F : 1;\n")
    database = cantools.database.load_string(float_dbc, database_format="dbc", strict=True)
    with pytest.raises(CodecError, match="float"):
        Codec(database)


def test_lookup_errors(db):
    codec = Codec.for_database(db)
    assert Codec.for_database(db) is codec
    assert codec.for_frame(0x101).name == "DYN_FZMZ"
    assert codec.for_frame(0x101, True) is None
    with pytest.raises(CodecError):
        codec.message("NOPE")
    with pytest.raises(CodecError):
        codec.message("DYN_FZMZ").signal("nope")
