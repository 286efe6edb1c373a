"""dbc/flexrig.dbc: loads with cantools, every message round-trips through the codec with E2E,
value tables mirror the firmware's enums, the schema fits the bus, no ID is repeated in Python."""
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_model import CommandResult, Fault, State
from hal.busload import bus_load, frame_bits
from hal.codec import COUNTER, CRC, DEFAULT_DBC, Codec, E2EReceiver

CODEC = Codec()
ROOT = Path(__file__).resolve().parents[1]


def test_cantools_dump_loads_the_schema():
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DEFAULT_DBC)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in CODEC.by_name:
        assert name in r.stdout


def test_every_message_has_counter_crc_and_a_distinct_data_id():
    ids = [s.data_id for s in CODEC.by_name.values()]
    assert len(set(ids)) == len(ids) and 0 not in ids
    for spec in CODEC.by_name.values():
        sigs = {s.name: s for s in spec.message.signals}
        assert sigs[CRC].start == 0 and sigs[CRC].length == 8
        assert sigs[COUNTER].start == 8 and sigs[COUNTER].length == 4
        assert spec.message.comment, f"{spec.name} has no comment"


def test_cyclic_messages_have_cycle_times_and_events_have_none():
    cyc = {n: s.cycle_s for n, s in CODEC.by_name.items()}
    assert cyc["TorqueCommand"] == cyc["MotorFeedback"] == cyc["StrainSample"] == cyc["TipAccel"] == 0.001
    assert cyc["FwStatus"] == 0.01
    assert cyc["OperatorCommand"] is None and cyc["EStop"] is None and cyc["GainConfig"] is None


def test_value_tables_mirror_the_firmware_enums():
    db = CODEC.db
    st_choices = {int(k): str(v) for k, v in db.get_message_by_name("FwStatus").get_signal_by_name("FwState").choices.items()}
    assert st_choices == {s.value: s.name for s in State}
    flags = {int(k): str(v) for k, v in db.get_message_by_name("FwStatus").get_signal_by_name("FaultFlags").choices.items()}
    assert flags == {f.value: name for name, f in Fault.__members__.items()}
    res = {int(k): str(v) for k, v in db.get_message_by_name("FwStatus").get_signal_by_name("ConfigResult").choices.items()}
    assert res == {r.value: r.name for r in CommandResult}


def test_schema_covers_the_papers_case_with_margin():
    assert CODEC.signal_range("TorqueCommand", "TorqueCmd")[1] >= 3 * 7.29  # peak torque of the kf cases
    assert CODEC.signal_range("StrainSample", "Strain0")[1] >= 5 * 0.4 * 1e3  # 0.4 1/m at c = 1 mm, in ustrain
    assert CODEC.signal_range("TipAccel", "TipAcceleration")[1] >= 5 * 8.1  # peak tip acceleration, m/s^2
    assert CODEC.signal_range("FwAccum", "Accum0")[1] >= 5 * 0.035  # peak accumulator of kf500


def test_bus_load_fits_half_of_1mbit_at_1khz():
    assert frame_bits(8) == 135 and frame_bits(4) == 95  # worst-case stuffing, standard IDs
    load = bus_load(CODEC, 1_000_000)
    assert load["percent"] <= 50.0
    assert bus_load(CODEC, 500_000)["percent"] > 50.0  # the same schema does not fit 500 kbit/s


def signal_values(spec):
    out = {}
    for s in spec.message.signals:
        if s.name in (CRC, COUNTER):
            continue
        lo, hi = float(s.minimum), float(s.maximum)
        out[s.name] = st.floats(lo, hi, allow_nan=False)
    return st.fixed_dictionaries(out)


@pytest.mark.parametrize("name", sorted(CODEC.by_name))
@given(data=st.data())
def test_every_message_round_trips_across_its_range_within_resolution(name, data):
    spec = CODEC.spec(name)
    values = data.draw(signal_values(spec))
    fid, payload = CODEC.encode(name, values)
    rx = E2EReceiver(CODEC)
    got = rx.decode(fid, payload)
    assert isinstance(got, tuple) and got[0] == name
    for sig, v in values.items():
        res = spec.message.get_signal_by_name(sig).scale
        assert abs(got[1][sig] - v) <= res / 2 + 1e-9 * max(1.0, abs(v)), sig


def test_no_can_id_or_scale_is_repeated_in_python():
    sources = [p for d in ("firmware_model", "hal", "sim_plant", "flexrig") for p in (ROOT / d).rglob("*.py")]
    text = "\n".join(p.read_text() for p in sources)
    for spec in CODEC.by_name.values():
        assert not re.search(rf"\b0x0*{spec.frame_id:x}\b", text, re.I), f"frame ID of {spec.name} written in Python"
    assert "0.000383495" not in text and "16384" not in text  # the encoder resolution lives in the DBC
    assert not re.search(r"import (can|cantools)\b", "\n".join(p.read_text() for p in (ROOT / "firmware_model").rglob("*.py")))
