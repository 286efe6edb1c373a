"""The references keep up with what they describe: docs/rig-file.md and examples/rig.toml with the
keys the loader accepts (a key added to a config dataclass and left undocumented fails here), and
docs/can-schema.md with the DBC's messages."""
import re
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest

from firmware_model import Channel
from flexrig.rigfile import CIA402_ONLY, FIRMWARE_KEYS, ODRIVE_ONLY, TOP, BusConfig, IdentificationInfo, RunConfig, load_rig
from hal.drivers import Mounting
from rig import AccelConfig, DriverConfig, GaugeConfig
from sim_plant import BeamParams, ModelConfig
from sim_plant.hub import HubConfig

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


def _names(cls, drop=()):
    return {f.name for f in fields(cls)} - set(drop)


# what each table accepts, from the definitions the loader reads them with
ACCEPTED = {
    "plant": _names(BeamParams), "model": _names(ModelConfig), "run": _names(RunConfig), "bus": _names(BusConfig),
    "firmware": FIRMWARE_KEYS - {"channels"}, "firmware.channels": _names(Channel),
    "driver": _names(DriverConfig, ("odrive_config", "cia402_config")) | set(CIA402_ONLY),
    "mounting": _names(Mounting), "strain_gauges": _names(GaugeConfig), "accelerometer": _names(AccelConfig),
    "identification": _names(IdentificationInfo),
    "hub": _names(HubConfig),
}


def test_the_tables_listed_are_the_loaders():
    assert set(ACCEPTED) - {"firmware.channels"} == TOP


@pytest.mark.parametrize("table", sorted(ACCEPTED))
def test_every_accepted_key_is_in_the_reference(table):
    text = (ROOT / "docs" / "rig-file.md").read_text()
    section = re.search(rf"^### `\[+{re.escape(table)}\]+`.*?(?=^### |\Z)", text, re.S | re.M)
    assert section, f"docs/rig-file.md has no section for [{table}]"
    missing = sorted(k for k in ACCEPTED[table] if f"`{k}`" not in section.group(0))
    assert not missing, f"[{table}] keys missing from docs/rig-file.md: {missing}"


def test_the_main_example_shows_every_key_of_the_rigs_own_driver():
    """examples/rig.toml is the one to copy: every key a flexrig-driven rig reads is in it."""
    data = tomllib.loads((ROOT / "examples" / "rig.toml").read_text())
    vendor = set(ODRIVE_ONLY) | set(CIA402_ONLY) | {"node_id", "odrive_config", "cia402_config", "torque_constant_nm_per_a"}
    for table, keys in ACCEPTED.items():
        if table == "firmware.channels":
            given = set(data["firmware"]["channels"][0])
        elif table in ("strain_gauges",):
            given = set(data[table][0])
        else:
            given = set(data.get(table, {})) - {"channels"}
        want = keys - vendor
        assert want <= given, f"examples/rig.toml [{table}] lacks {sorted(want - given)}"


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_loads(path):
    rig = load_rig(path)
    assert rig.source == str(path)


def test_the_schema_reference_lists_every_message_of_the_dbc():
    import cantools
    text = (ROOT / "docs" / "can-schema.md").read_text()
    rows = dict(re.findall(r"^\| (0x[0-9a-f/x]+) \| ([A-Za-z/]+) \|", text, re.M))
    listed = {(int(i, 16), n) for ids, names in rows.items() for i, n in zip(ids.split("/"), names.split("/"))}
    db = cantools.database.load_file(ROOT / "dbc" / "flexrig.dbc")
    assert listed == {(m.frame_id, m.name) for m in db.messages}
